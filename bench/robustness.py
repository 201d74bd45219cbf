"""The default controller on every shipped plant (not a test: prints one table).

Every plant x parameter set x scenario (ramp, parabola, u_shape, lane_change) through
:func:`lpv_mpc_av.sim.simulate`, on the process pool of :mod:`lpv_mpc_av.parallel`, with the
controller as ``lpv-mpc sim`` builds it (``lpv``, preset auto: the thesis setting on the thesis's
three scenarios, config/controller.yaml on the lane change) and its vehicle model either as
configured (the thesis's Chevrolet parameters) or, with ``--vehicle-from-plant``, the plant's
equivalent linear-tyre parameters. Columns: cross-track RMS / max [m], outcome, p99 of the
controller step [ms], RMS steering rate of the commands [rad/s].

Usage: python bench/robustness.py [--workers 2] [--results out/robustness.jsonl] [--scenarios ramp,parabola,u_shape,lane_change]
       [--plants linear,linear-servo-delay,pacejka-dry,pacejka-snow,cr-st,cr-std,cr-mb] [--duration T]
"""
import argparse
import concurrent.futures as cf
import json
import os
import sys
import time

import numpy as np

SCENARIOS = ("ramp", "parabola", "u_shape", "lane_change")
PLANTS = ("linear", "linear-servo-delay", "pacejka-dry", "pacejka-snow", "cr-st", "cr-std", "cr-mb")


def plant_cases(names):
    from lpv_mpc_av.params import COMMONROAD_SETS, plant_config
    out = []
    for name in names:
        if name == "linear":
            out.append(plant_config("linear"))
        elif name == "linear-servo-delay":
            out.append(plant_config("linear").replace(servo_tau=0.05, servo_rate=0.4, delay=0.1))
        elif name.startswith("pacejka-"):
            out.append(plant_config("pacejka", name.split("-", 1)[1]))
        else:
            out += [plant_config(name, str(s)) for s in COMMONROAD_SETS]
    return out


def run_case(case):
    """One closed loop: (plant config, scenario, matched, duration) -> figures."""
    plant, scenario, matched, duration = case
    from av_plant_sim.plants import equivalent_vehicle
    from lpv_mpc_av.params import default_controller_config, thesis_preset
    from lpv_mpc_av.sim import simulate
    from reference_publisher.references import make_reference
    cfg = thesis_preset(scenario, "lpv") if scenario in ("ramp", "parabola", "u_shape") else \
        default_controller_config().replace(formulation="lpv")
    base_vehicle = cfg.vehicle
    if matched:
        cfg = cfg.replace(vehicle=equivalent_vehicle(plant, cfg.vehicle))
    t0 = time.perf_counter()
    r = simulate(make_reference(scenario), cfg, duration=duration, plant=plant, plant_vehicle=base_vehicle)
    m = r.metrics
    ddelta = np.diff(np.concatenate([[0.0], r.inputs[:, 0]])) / cfg.mpc.ts if len(r.inputs) else np.zeros(1)
    return {"plant": plant.label(), "scenario": scenario, "matched": matched,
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
    args = ap.parse_args()
    from lpv_mpc_av.parallel import ProcessPoolEvaluator
    plants = plant_cases(args.plants.split(","))
    scenarios = args.scenarios.split(",")
    cases = [(p, s, matched, args.duration) for p in plants for s in scenarios for matched in (False, True)]
    done = []
    if args.results and os.path.exists(args.results):
        with open(args.results) as fh:
            done = [json.loads(line) for line in fh if line.strip()]
    have = {(r["plant"], r["scenario"], r["matched"]) for r in done}
    todo = [c for c in cases if (c[0].label(), c[1], c[2]) not in have]
    t0 = time.perf_counter()
    results = list(done)
    # the evaluators map objectives to floats; these runs return dicts, so use the same pool directly
    with ProcessPoolEvaluator(args.workers) as ev:
        pool = ev._executor()
        futures = [pool.submit(run_case, c) for c in todo]
        for fut in cf.as_completed(futures):
            r = fut.result()
            results.append(r)
            print(f"  {len(results)}/{len(cases)}: {r['plant']} / {r['scenario']} / matched {r['matched']}: "
                  f"max {r['max']:.4f} m, {r['outcome']} ({r['wall_s']:.1f} s)", file=sys.stderr, flush=True)
            if args.results:
                with open(args.results, "a") as fh:
                    fh.write(json.dumps(r) + "\n")
    wall = time.perf_counter() - t0
    by = {(r["plant"], r["scenario"], r["matched"]): r for r in results}
    print(f"# robustness: lpv (preset auto), {len(cases)} closed loops ({len(todo)} run now) on {args.workers} "
          f"workers in {wall:.0f} s")
    print("| plant | scenario | cross-track RMS [m] | max [m] | outcome | p99 step [ms] | steering rate RMS [rad/s] "
          "| matched model: RMS [m] | max [m] | outcome |")
    print("|---|---|---:|---:|---|---:|---:|---:|---:|---|")
    for p in plants:
        for s in scenarios:
            a, b = by[(p.label(), s, False)], by[(p.label(), s, True)]
            qa = f", {a['qp_failures']} QP failures" if a["qp_failures"] else ""
            qb = f", {b['qp_failures']} QP failures" if b["qp_failures"] else ""
            print(f"| {p.label()} | {s} | {a['rms']:.4f} | {a['max']:.4f} | {a['outcome']}{qa} | {a['p99_ms']:.3f} | "
                  f"{a['steer_rate_rms']:.4f} | {b['rms']:.4f} | {b['max']:.4f} | {b['outcome']}{qb} |", flush=True)
    slow = max(results, key=lambda r: r["wall_s"])
    print(f"\nslowest run: {slow['plant']} / {slow['scenario']}: {slow['wall_s']:.1f} s")


if __name__ == "__main__":
    main()
