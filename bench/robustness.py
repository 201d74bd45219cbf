"""The default controller on every shipped plant (not a test: prints one table).

Every plant x parameter set x scenario (ramp, parabola, u_shape, lane_change) through
:func:`lpv_mpc_av.sim.simulate`, on the process pool of :mod:`lpv_mpc_av.parallel`, with the
controller as ``lpv-mpc sim`` builds it (``lpv``, preset auto: the thesis setting on the thesis's
three scenarios, config/controller.yaml on the lane change) and its vehicle model either as
configured (the thesis's Chevrolet parameters) or, with ``--vehicle-from-plant``, the plant's
equivalent linear-tyre parameters. Columns: cross-track RMS / max [m], outcome, p99 of the
controller step [ms], RMS steering rate of the commands [rad/s].

The controller's robustness options (docs/robust.md): ``--controller-servo auto|T`` (the servo the
prediction assumes: ``auto`` = the plant's servo_tau, default 0), ``--controller-delay auto|D``
(actuation_delay; ``auto`` = the plant's delay), ``--disturbance-gain G``; ``--models
default,matched,identified`` chooses the vehicle-model columns to run: ``default`` the
controller's own (the thesis's SUV: an unknown vehicle), ``matched`` the plant's equivalent
linear-tyre parameters, ``identified`` what ``lpv-mpc identify --fit-servo`` fits to the 40 s
excitation run of that plant driven by the default controller (``controller-servo auto`` is then
the fitted servo lag, not the plant's). Plant ``linear-servo0.1-delay0.05``:
the linear plant with a 0.1 s servo (no rate limit) and a 0.05 s delay (target (c)).

Weights (``--weights preset,thesis,default,robust``: one column group per weight set and vehicle
model): ``preset`` the preset's own (the thesis's per scenario in the thesis setting,
config/controller.yaml's otherwise), ``thesis`` the thesis's weights of the scenario (its ramp
weights on the lane changes), ``default`` config/controller.yaml's, ``robust``
config/weights/robust.yaml, or any weights file. ``--measurements`` writes the table, after the
command that made it, into docs/measurements.md between ``<!-- robustness:begin -->`` and
``<!-- robustness:end -->``.

Usage: python bench/robustness.py [--workers 2] [--results out/robustness.jsonl] [--scenarios ramp,parabola,u_shape,lane_change[,dlc_untimed]]
       [--plants linear,linear-servo-delay,pacejka-dry,pacejka-snow,cr-st,cr-std,cr-mb,linear-servo0.1-delay0.05] [--duration T]
       [--controller-servo auto|T] [--controller-delay auto|D] [--disturbance-gain G] [--models default,matched,identified] [--preset auto|thesis|default]
       [--weights preset,thesis,default,robust] [--measurements]
"""
import argparse
import concurrent.futures as cf
import json
import os
import re
import sys
import time

import numpy as np

SCENARIOS = ("ramp", "parabola", "u_shape", "lane_change")
OPTIONAL = ("dlc_untimed",)  # the same double lane change untimed (a planner's path), speed planned, 10 m/s


def make_scenario(name):
    from av_foundation.references import UntimedPath, make_reference
    if name == "dlc_untimed":
        xs = np.linspace(0.0, 200.0, 801)
        z1 = 2.4 / 25.0 * (xs - 45.0) - 1.2
        z2 = 2.4 / 21.95 * (xs - 95.0) - 1.2
        ys = 3.5 / 2 * (1 + np.tanh(z1)) - 3.5 / 2 * (1 + np.tanh(z2))
        # 16 s: the manoeuvre (x = 45-130 m) and 30 m after it, before the stop at the path's end (at
        # 1.1 vx_min the CommonRoad cars leave the Vx domain whatever the controller does)
        return UntimedPath(xs, ys, target_speed=10.0, name="dlc_untimed", sim_time=16.0)
    return make_reference(name)
PLANTS = ("linear", "linear-servo-delay", "pacejka-dry", "pacejka-snow", "cr-st", "cr-std", "cr-mb")


def plant_cases(names):
    from av_foundation.params import COMMONROAD_SETS, plant_config
    out = []
    for name in names:
        if name == "linear":
            out.append(plant_config("linear"))
        elif name == "linear-servo-delay":
            out.append(plant_config("linear").replace(servo_tau=0.05, servo_rate=0.4, delay=0.1))
        elif name == "linear-servo0.1-delay0.05":
            out.append(plant_config("linear").replace(servo_tau=0.1, delay=0.05))
        elif name.startswith("pacejka-"):
            out.append(plant_config("pacejka", name.split("-", 1)[1]))
        else:
            out += [plant_config(name, str(s)) for s in COMMONROAD_SETS]
    return out


def controller_options(plant, servo, delay, gain, preset="auto", identified=False):
    """The MPCSettings fields of the robustness options for this plant ("auto": the plant's value;
    the identified model's servo lag for the identified model, set in run_case), and the preset
    (auto: the thesis setting on ramp / parabola / u_shape, the shipped default otherwise)."""
    pick = lambda v, own: own if v == "auto" else float(v)  # noqa: E731
    out = {"servo_tau": pick(servo, plant.servo_tau), "actuation_delay": pick(delay, plant.delay),
           "disturbance_gain": float(gain)}
    if identified and servo == "auto":
        out["servo_tau_auto"] = 1.0
    if preset != "auto":
        out["preset"] = preset
    return out


def model_of(r):
    """The vehicle model of a result line (lines written before the identified model: ``matched``)."""
    return r.get("model") or ("matched" if r.get("matched") else "default")


def options_label(opts):
    fitted = opts.get("servo_tau_auto")
    return ", ".join("servo_tau fitted" if k == "servo_tau_auto" else
                     f"{k} {v:g}" if not isinstance(v, str) else f"preset {v}"
                     for k, v in opts.items() if v and not (fitted and k == "servo_tau")) or "none"


_IDENTIFIED = {}


def identified(plant):
    """(vehicle, servo lag) that ``lpv-mpc identify --fit-servo`` fits (mass and axle distances
    given, as a user measures them) to the 40 s excitation run of ``plant`` driven by the default
    controller; once per plant and process."""
    key = plant.label()
    if key not in _IDENTIFIED:
        import dataclasses
        from av_plant_sim.plants import equivalent_vehicle
        from lpv_mpc_av.identify import Dataset, fit
        from av_foundation.params import default_controller_config
        from lpv_mpc_av.sim import simulate
        from av_foundation.references import make_reference
        cfg = default_controller_config()
        g = equivalent_vehicle(plant, cfg.vehicle)
        base = dataclasses.replace(cfg.vehicle, mass=g.mass, lf=g.lf, lr=g.lr, mu=g.mu)
        run = simulate(make_reference("excite"), cfg, plant=plant, duration=40.0)
        if run.aborted:
            raise RuntimeError(f"{key}: the excitation run failed: {run.aborted}")
        f = fit([Dataset(run.t, run.states, run.inputs, name=key)], base, fit_servo=True)
        _IDENTIFIED[key] = (f.vehicle, round(float(f.servo_tau), 3))
    return _IDENTIFIED[key]


def case_weights(spec, scenario, cfg):
    """The Weights of ``--weights`` entry ``spec`` for this scenario (``preset``: cfg's own)."""
    from av_foundation.params import default_controller_config, load_weights
    if spec == "preset":
        return cfg.weights
    if spec == "thesis":
        return load_weights("thesis", scenario if scenario in ("ramp", "parabola", "u_shape") else "ramp")
    if spec == "default":
        return default_controller_config().weights
    return load_weights(spec, scenario)


def run_case(case):
    """One closed loop: (plant config, scenario, vehicle model, duration, controller options, weights) -> figures."""
    plant, scenario, model, duration, opts, weights = case
    opts = dict(opts)
    preset = opts.pop("preset", "auto")
    import dataclasses
    from av_plant_sim.plants import equivalent_vehicle
    from av_foundation.params import default_controller_config, thesis_preset
    from lpv_mpc_av.sim import simulate
    thesis = preset == "thesis" or (preset == "auto" and scenario in ("ramp", "parabola", "u_shape"))
    cfg = thesis_preset(scenario if scenario in ("ramp", "parabola", "u_shape") else "ramp", "lpv") if thesis else \
        default_controller_config().replace(formulation="lpv")
    base_vehicle = cfg.vehicle
    if model == "matched":
        cfg = cfg.replace(vehicle=equivalent_vehicle(plant, cfg.vehicle))
    elif model == "identified":
        vehicle, servo = identified(plant)
        cfg = cfg.replace(vehicle=vehicle)
        if opts.get("servo_tau_auto"):
            opts["servo_tau"] = servo
    opts.pop("servo_tau_auto", None)
    cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, **opts), weights=case_weights(weights, scenario, cfg))
    t0 = time.perf_counter()
    r = simulate(make_scenario(scenario), cfg, duration=duration, plant=plant, plant_vehicle=base_vehicle)
    m = r.metrics
    ddelta = np.diff(np.concatenate([[0.0], r.inputs[:, 0]])) / cfg.mpc.ts if len(r.inputs) else np.zeros(1)
    return {"plant": plant.label(), "scenario": scenario, "model": model, "options": options_label(opts),
            "weights": weights,
            "rms": m.get("cross_track_rms_m", float("nan")), "max": m.get("cross_track_max_m", float("nan")),
            "outcome": (r.aborted.split(":")[0] + f" ({r.t[-1]:.0f} s)") if r.aborted else "completed",
            "qp_failures": r.qp_failures,
            "p99_ms": float(np.percentile(r.step_s, 99) * 1e3) if len(r.step_s) else float("nan"),
            "steer_rate_rms": float(np.sqrt(np.mean(ddelta ** 2))), "wall_s": time.perf_counter() - t0}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--plants", default=",".join(PLANTS))
    ap.add_argument("--duration", type=float, default=None, help="simulated time (default: each scenario's)")
    ap.add_argument("--results", default=None, metavar="FILE.jsonl",
                    help="append each run's figures here as it completes, and skip the runs already in it")
    ap.add_argument("--controller-servo", default="0", help="servo_tau of the prediction: auto (the plant's) or seconds")
    ap.add_argument("--controller-delay", default="0", help="actuation_delay: auto (the plant's) or seconds")
    ap.add_argument("--disturbance-gain", type=float, default=0.0)
    ap.add_argument("--models", default="default,matched",
                    help="vehicle models to run: default,matched,identified")
    ap.add_argument("--preset", choices=("auto", "thesis", "default"), default="auto",
                    help="auto: the thesis setting (Np = Nc = 10, its weights) on ramp / parabola / u_shape, "
                         "config/controller.yaml (Np 30, Nc 15) on the others; thesis / default: that one everywhere")
    ap.add_argument("--weights", default="preset",
                    help="weight sets to run, comma-separated: preset, thesis, default, robust or a weights file")
    ap.add_argument("--measurements", action="store_true",
                    help="write the table into docs/measurements.md between <!-- robustness:begin --> and "
                         "<!-- robustness:end -->")
    args = ap.parse_args()
    from lpv_mpc_av.parallel import ProcessPoolEvaluator
    plants = plant_cases(args.plants.split(","))
    scenarios = args.scenarios.split(",")
    models = args.models.split(",")
    bad = [m for m in models if m not in ("default", "matched", "identified")]
    if bad:
        ap.error(f"--models: unknown {bad}")
    weight_sets = args.weights.split(",")
    columns = [(m, w) for w in weight_sets for m in models]
    key = lambda r: (r["plant"], r["scenario"], model_of(r), r.get("options", "none"),  # noqa: E731
                     r.get("weights", "preset"))
    cases = [(p, s, m, args.duration,
              controller_options(p, args.controller_servo, args.controller_delay, args.disturbance_gain, args.preset,
                                 identified=m == "identified"),
              w)
             for p in plants for s in scenarios for (m, w) in columns]
    done = []
    if args.results and os.path.exists(args.results):
        with open(args.results) as fh:
            done = [json.loads(line) for line in fh if line.strip()]
    wanted = {(c[0].label(), c[1], c[2], options_label(c[4]), c[5]) for c in cases}
    done = [r for r in done if key(r) in wanted]
    have = {key(r) for r in done}
    todo = [c for c in cases if (c[0].label(), c[1], c[2], options_label(c[4]), c[5]) not in have]
    t0 = time.perf_counter()
    results = list(done)
    # the evaluators map objectives to floats; these runs return dicts, so use the same pool directly
    with ProcessPoolEvaluator(args.workers) as ev:
        pool = ev._executor()
        futures = [pool.submit(run_case, c) for c in todo]
        for fut in cf.as_completed(futures):
            r = fut.result()
            results.append(r)
            print(f"  {len(results)}/{len(cases)}: {r['plant']} / {r['scenario']} / {r['model']} model / "
                  f"weights {r['weights']}: "
                  f"max {r['max']:.4f} m, {r['outcome']} ({r['wall_s']:.1f} s)", file=sys.stderr, flush=True)
            if args.results:
                with open(args.results, "a") as fh:
                    fh.write(json.dumps(r) + "\n")
    wall = time.perf_counter() - t0
    by = {(r["plant"], r["scenario"], model_of(r), r.get("weights", "preset")): r for r in results}
    lines = [f"robustness: lpv (preset {args.preset}), {len(cases)} closed loops; controller options: servo "
             f"{args.controller_servo}, delay {args.controller_delay}, disturbance gain {args.disturbance_gain:g}"]
    head = {m: f"{m} model" for m in models}
    lines.append("| plant | scenario | controller options | " + " | ".join(
        f"{head[m]}, {w} weights: RMS / max [m] | outcome | p99 step [ms] | steering rate RMS [rad/s]"
        for m, w in columns) + " |")
    lines.append("|---|---|---|" + "---:|---|---:|---:|" * len(columns))
    for c in cases:
        if (c[2], c[5]) != columns[0]:
            continue
        p, s = c[0], c[1]
        cells = []
        for m, w in columns:
            a = by[(p.label(), s, m, w)]
            qa = f", {a['qp_failures']} QP failures" if a["qp_failures"] else ""
            cells.append(f"{a['rms']:.4f} / {a['max']:.4f} | {a['outcome']}{qa} | {a['p99_ms']:.3f} | "
                         f"{a['steer_rate_rms']:.4f}")
        lines.append(f"| {p.label()} | {s} | {options_label(c[4])} | " + " | ".join(cells) + " |")
    print(f"# {lines[0]} ({len(todo)} run now on {args.workers} workers in {wall:.0f} s)")
    print("\n".join(lines[1:]), flush=True)
    if args.measurements:
        argv = re.sub(r"\s*--(results|workers)[ =]\S+|\s*--measurements", "", " ".join(sys.argv[1:])).strip()
        write_measurements(lines, argv)
    slow = max(results, key=lambda r: r["wall_s"])
    print(f"\nslowest run: {slow['plant']} / {slow['scenario']}: {slow['wall_s']:.1f} s")


def write_measurements(lines, argv: str) -> None:
    """Put this table, after the command that made it, into docs/measurements.md's robustness block."""
    from lpv_mpc_av.tools.doc_blocks import MEASUREMENTS, write_block
    body = (f"`python bench/robustness.py {argv}` ({lines[0]}; cross-track error; the p99 step is the "
            "wall clock of a worker sharing the machine):\n\n" + "\n".join(lines[1:]))
    write_block(MEASUREMENTS, "robustness", body)
    print(f"wrote the table into {MEASUREMENTS}", file=sys.stderr)


if __name__ == "__main__":
    main()
