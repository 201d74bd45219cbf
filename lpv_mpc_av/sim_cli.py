"""``lpv-mpc sim``: one closed-loop run without ROS, written to DIR/timeseries.csv, DIR/metrics.json
and (with --plot) PNG figures."""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib
import sys

import numpy as np

from av_foundation.exit_codes import EXIT_RUN_FAILED
from av_foundation.params import (CONTROLLERS, DISCRETISATIONS, QP_SOLVERS, THESIS_WEIGHTS, ParameterError,
                               default_controller_config, load_weights, thesis_preset)
from lpv_mpc_av.sim import STEP_CLASSES
from av_foundation.references import ReferenceError, make_reference

THESIS_SCENARIOS = tuple(THESIS_WEIGHTS)


def add_config_arguments(p):
    p.add_argument("--scenario", default="u_shape",
                   help="ramp, parabola, u_shape, lane_change or a CSV path of waypoints (t,X,Y or X,Y)")
    p.add_argument("--speed", type=float, default=None,
                   help="target speed [m/s] for an untimed CSV path (X,Y): the controller plans the speed "
                        "profile (curvature, acceleration limits, stop at the end); default: target_speed "
                        "of config/controller.yaml")
    p.add_argument("--preset", choices=("auto", "thesis", "default"), default="auto",
                   help="thesis: Np = Nc = 10, Ts 0.05 s, thesis weights; default: config/controller.yaml; "
                        "auto: thesis for ramp/parabola/u_shape on the linear plant, default otherwise")
    p.add_argument("--ts", type=float, default=None, help="sampling time [s]")
    p.add_argument("--horizon", type=int, default=None, help="prediction horizon Np [steps]")
    p.add_argument("--control-horizon", type=int, default=None, help="control horizon Nc (default: = Np)")
    p.add_argument("--actuation-delay", type=float, default=None,
                   help="actuation delay the controller compensates [s] (default: the preset's, 0)")
    p.add_argument("--discretisation", choices=DISCRETISATIONS, default=None,
                   help="prediction over one step: euler (the thesis's), rk4, zoh (exact); default: the "
                        "preset's (thesis: euler; default: config/controller.yaml)")
    p.add_argument("--qp-solver", choices=QP_SOLVERS, default=None,
                   help="QP solver: osqp (ADMM, the default) or daqp (dense active set, exact optimum); "
                        "default: config/controller.yaml's qp_solver")
    p.add_argument("--servo-tau", type=float, default=None,
                   help="steering-servo time constant the controller's prediction assumes [s] (default 0: none; docs/robust.md)")
    p.add_argument("--disturbance-gain", type=float, default=None,
                   help="offset-free tracking: gain of the disturbance estimate in [0, 1] (default 0: off; docs/robust.md)")
    p.add_argument("--weights", default=None,
                   help="'thesis' (per-scenario thesis weights), a scenario name, a YAML file "
                        "(controller node format, e.g. tune's weights.yaml) or a file shipped in config/weights/ "
                        "by name ('robust': the robust-PSO weights, docs/tuning.md)")


def add_plant_arguments(p):
    from av_foundation.params import PLANT_MODELS
    p.add_argument("--plant", choices=PLANT_MODELS, default=None,
                   help="the simulated vehicle: linear (the controller's own model, default), pacejka (the same "
                        "with magic-formula tyres), cr-st / cr-std / cr-mb (CommonRoad single-track, drift, "
                        "multi-body); defaults from config/plants/NAME.yaml")
    p.add_argument("--plant-params", default=None, metavar="FILE.yaml|SET",
                   help="plant options: a YAML file (servo_tau, servo_rate, delay, substeps, vehicle_set, friction, "
                        "pacejka_*), a CommonRoad set 1|2|3 (Ford Escort, BMW 320i, VW Vanagon) or a Pacejka "
                        "surface dry|wet|snow|ice")
    p.add_argument("--vehicle-from-plant", action="store_true",
                   help="give the controller the plant's equivalent linear-tyre parameters (CommonRoad: the set's "
                        "mass, inertia, geometry and ST tyre stiffness) instead of config's vehicle")


def build_plant(args, cfg):
    """(PlantConfig, controller config, plant_vehicle) of the plant options: with
    --vehicle-from-plant the controller gets the plant's equivalent vehicle parameters, the bicycle
    plants keep the configured ones."""
    from av_plant_sim.plants import equivalent_vehicle
    from av_foundation.params import plant_config
    pc = plant_config(getattr(args, "plant", None), getattr(args, "plant_params", None))
    if getattr(args, "vehicle_from_plant", False):
        return pc, cfg.replace(vehicle=equivalent_vehicle(pc, cfg.vehicle)), cfg.vehicle
    return pc, cfg, None


def build_config(args, controller: str):
    """ControllerConfig from the preset and the command-line overrides. ``auto`` picks the thesis
    preset for a thesis scenario on the controller's own linear plant only: its weights were tuned
    for that plant, so with any other ``--plant`` it picks ``default`` and says so on stderr."""
    scenario = args.scenario
    preset = args.preset
    if preset == "auto":
        preset = "thesis" if scenario in THESIS_SCENARIOS else "default"
        plant = getattr(args, "plant", None)
        if preset == "thesis" and plant not in (None, "linear"):
            preset = "default"
            print(f"lpv-mpc sim: note: --preset auto uses the default preset on the {plant} plant (the thesis "
                  f"weights were tuned for the linear plant; --preset thesis to use them anyway)", file=sys.stderr)
    cfg = thesis_preset(scenario, controller) if preset == "thesis" else \
        default_controller_config().replace(formulation=controller)
    mpc = cfg.mpc
    kw = {}
    if args.ts is not None:
        kw["ts"] = args.ts
    if args.horizon is not None:
        kw["horizon"] = args.horizon
        kw["control_horizon"] = args.control_horizon or args.horizon
    elif args.control_horizon is not None:
        kw["control_horizon"] = args.control_horizon
    if getattr(args, "actuation_delay", None) is not None:
        kw["actuation_delay"] = args.actuation_delay
    if getattr(args, "discretisation", None) is not None:
        kw["discretisation"] = args.discretisation
    for name in ("servo_tau", "disturbance_gain", "qp_solver"):
        if getattr(args, name, None) is not None:
            kw[name] = getattr(args, name)
    if kw:
        cfg = cfg.replace(mpc=dataclasses.replace(mpc, **kw))
    if args.weights is not None:
        cfg = cfg.replace(weights=load_weights(args.weights, scenario))
    return cfg, preset


def configure_parser(p):
    add_config_arguments(p)
    add_plant_arguments(p)
    p.add_argument("--controller", choices=CONTROLLERS, default="lpv")
    p.add_argument("--duration", type=float, default=None, help="simulated time [s] (default: the scenario's)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--plot", action="store_true", help="write PNG figures of path, inputs and errors")


def write_outputs(result, out: pathlib.Path, extra: dict | None = None) -> dict:
    from lpv_mpc_av.metrics import cross_track, reference_states
    out.mkdir(parents=True, exist_ok=True)
    ref = reference_states(result.reference, result.t)
    path_t = np.linspace(0, max(result.reference.t_end, float(result.t[-1])),
                         max(2, int(max(result.reference.t_end, float(result.t[-1])) / 0.01) + 1))
    s = result.reference.sample(path_t)
    ct = cross_track(result.states[:, 4:6], np.column_stack([s.x, s.y]))
    cols = ["t", "Vx", "Vy", "psi", "psidot", "X", "Y", "delta", "a", "step_ms", "qp_solve_ms", "qp_iter",
            "solved", "qp_class", "X_ref", "Y_ref", "psi_ref", "Vx_ref", "cross_track_m"]
    with open(out / "timeseries.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        K = len(result.inputs)
        for k in range(len(result.t)):
            row = [repr(float(result.t[k]))] + [repr(float(v)) for v in result.states[k]]
            if k < K:
                row += [repr(float(result.inputs[k, 0])), repr(float(result.inputs[k, 1])),
                        f"{result.step_s[k] * 1e3:.6f}", f"{result.qp_solve_s[k] * 1e3:.6f}",
                        str(int(result.qp_iter[k])), str(int(result.solved[k])),
                        STEP_CLASSES[int(result.status[k])]]
            else:
                row += [""] * 7
            row += [repr(float(ref[k, 4])), repr(float(ref[k, 5])), repr(float(ref[k, 2])),
                    repr(float(ref[k, 0])), f"{ct[k]:.9f}"]
            w.writerow(row)
    cfg = result.cfg
    metrics = dict(result.metrics)
    metrics["config"] = {"formulation": cfg.formulation, "mpc": dataclasses.asdict(cfg.mpc),
                         "weights": {"q_diag": list(cfg.weights.q), "r_diag": list(cfg.weights.r)},
                         "constraints": dataclasses.asdict(cfg.constraints)}
    if extra:
        metrics.update(extra)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics


def plot_run(result, out: pathlib.Path):
    from lpv_mpc_av import plots
    from lpv_mpc_av.metrics import reference_states
    ref = reference_states(result.reference, result.t)
    run = {"t": result.t, "states": result.states, "inputs": result.inputs, "ref": ref,
           "label": result.cfg.formulation, "step_ms": result.step_s * 1e3}
    ref_xy = result.reference.path_xy()
    return [plots.path_figure([run], ref_xy, out / "path.png", f"{result.reference.name}: {result.cfg.formulation}"),
            plots.inputs_figure([run], out / "inputs.png"), plots.errors_figure([run], out / "errors.png")] \
        + plots.speed_figures([run], result.reference, out)  # untimed paths: planned speed vs Vx


MAX_DURATION = 86400.0  # [s] one simulated day: longer runs would hold millions of steps in memory


def check_duration(duration) -> None:
    """ParameterError unless --duration is a finite number in (0, MAX_DURATION]."""
    if duration is None:
        return
    if not (math.isfinite(duration) and 0 < duration <= MAX_DURATION):
        raise ParameterError(f"--duration must be a number of seconds in (0, {MAX_DURATION:g}], got {duration}")


def prepare_out(out: pathlib.Path) -> None:
    """Create the output directory; ParameterError when it is a file or cannot be created."""
    if out.exists() and not out.is_dir():
        raise ParameterError(f"--out {out} is a file, not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"--out {out}: cannot create the directory ({exc.strerror or exc})") from None


def run(args) -> int:
    from lpv_mpc_av.sim import simulate
    out = pathlib.Path(args.out)
    try:
        check_duration(args.duration)
        reference = make_reference(args.scenario, speed=args.speed)
        cfg, preset = build_config(args, args.controller)
        plant, cfg, plant_vehicle = build_plant(args, cfg)
        if args.duration is not None and args.duration < cfg.mpc.ts:
            raise ParameterError(f"--duration {args.duration} s is shorter than one control period ({cfg.mpc.ts} s)")
        prepare_out(out)
    except (ReferenceError, ParameterError, FileNotFoundError) as exc:
        print(f"lpv-mpc sim: error: {exc}", file=sys.stderr)
        return 2
    result = simulate(reference, cfg, duration=args.duration, plant=plant, plant_vehicle=plant_vehicle)
    metrics = write_outputs(result, out, {"preset": preset, "plant_config": dataclasses.asdict(plant),
                                          "vehicle_from_plant": bool(args.vehicle_from_plant)})
    if args.plot:
        plot_run(result, out)
    m = metrics
    nan = float("nan")
    print(f"{reference.name} / {cfg.formulation} on {plant.label()} ({preset} preset, Np={cfg.mpc.horizon}, "
          f"Nc={cfg.mpc.control_horizon}, Ts={cfg.mpc.ts}): cross-track RMS {m.get('cross_track_rms_m', nan):.4f} m, "
          f"max {m.get('cross_track_max_m', nan):.4f} m, QP failures {m.get('qp_failures', 0)}, "
          f"step median {m.get('step_ms_median', nan):.3f} ms"
          + (f"  [{result.aborted}]" if result.aborted else ""))
    print(f"wrote {out / 'timeseries.csv'} and {out / 'metrics.json'}" + (" and figures" if args.plot else ""))
    if result.aborted:  # as `lpv-mpc run`: a run that diverged or left the model's domain failed
        print(f"lpv-mpc sim: the run failed: {result.aborted} (exit {EXIT_RUN_FAILED})", file=sys.stderr)
        return EXIT_RUN_FAILED
    return 0
