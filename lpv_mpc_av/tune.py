"""``lpv-mpc tune``: PSO tuning of diag(Q) and diag(R), as in the thesis (section 4.4, Table 4.2).

Each fitness evaluation is one ROS-free closed-loop simulation (:func:`lpv_mpc_av.sim.simulate`);
the fitness is the thesis's: the trapezoidal time integral of the absolute error of all six states.
Runs that cannot be scored get a finite penalty instead (documented here and in docs/tuning.md):

- the closed loop diverges (more than ``ABORT_ERROR_M`` = 25 m off the reference: such weights are
  hopeless, and stopping early saves tuning time) or leaves the model's domain (Vx below 0.5 m/s):
  ``DIVERGED_PENALTY * (2 - completed fraction)``, so a run that lasted longer ranks better;
- QP failures (answered by the fallback plan): ``QP_FAILURE_PENALTY`` added per failure;
- weights the controller refuses (e.g. all of Q zero): ``INVALID_PENALTY``.

``--generations 30`` with ``--swarm 50`` is the thesis setting: 30 generations of 50 evaluations
(the initial swarm is generation 1), 1,500 closed-loop runs.

Robust tuning (``--plants SPEC``, :mod:`lpv_mpc_av.ensemble`; also several ``--scenario a,b``):
every particle is scored on every (scenario, plant) pair, each pair a separate closed loop with
the cost above (penalties included) and a separate task for the process pool or Dask
(:class:`RobustFitness`, a :class:`~lpv_mpc_av.parallel.PartedObjective`). Per scenario the
member costs c_1..c_M combine to ``mean(c) + kappa * tail(c)``, ``tail`` the mean of the worst
``ceil(tail_fraction * M)`` costs (default ``tail_fraction`` 0: the worst one, the max; 1: the
mean), ``kappa`` default 1; the fitness is the sum over the scenarios. The controller keeps its
own model: the plants are what it does not know.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import pathlib
import sys
import time

import numpy as np
import yaml

from lpv_mpc_av.parallel import PartedObjective
from av_foundation.params import (CONTROLLERS, Q_NAMES, R_NAMES, ControllerConfig, ParameterError, PlantConfig,
                               VehicleParams, Weights, THESIS_WEIGHTS)

LOWER = [0.0] * 8
UPPER = [50.0, 10.0, 10.0, 10.0, 100.0, 100.0, 1.0, 10.0]  # thesis Table 4.2 (docs/model.md)
NAMES = [f"q_{n}" for n in Q_NAMES] + [f"r_{n}" for n in R_NAMES]
DEFAULT_KAPPA = 1.0
DEFAULT_TAIL_FRACTION = 0.0
DIVERGED_PENALTY = 1e6
QP_FAILURE_PENALTY = 1e3
INVALID_PENALTY = 1e7
ABORT_ERROR_M = 25.0


@dataclasses.dataclass(frozen=True)
class ClosedLoopFitness:
    """Picklable objective: weights vector (8) -> thesis fitness of one closed-loop run."""
    scenario: str
    base: ControllerConfig
    duration: float | None = None
    speed: float | None = None
    plant: PlantConfig | None = None             # the simulated vehicle (None: the linear plant)
    plant_vehicle: VehicleParams | None = None   # the bicycle plants' parameters (None: the controller's)
    crosstrack_weight: float = 0.0               # cost += this x integral of |cross-track error| dt (0: the thesis's)
    steering_rate_weight: float = 0.0            # cost += this x integral of (d delta / dt)^2 dt (0: the thesis's)

    def __post_init__(self):
        check_cost_weight(self.crosstrack_weight)
        check_cost_weight(self.steering_rate_weight, "--steering-rate-weight")

    def evaluate(self, x, all_metrics: bool = True) -> dict:
        """Fitness of one closed loop (and, with ``all_metrics``, every metric of lpv-mpc sim)."""
        from lpv_mpc_av import metrics as M
        from lpv_mpc_av.sim import simulate
        from av_foundation.references import make_reference
        try:
            weights = Weights.from_vector(x)
        except ParameterError as exc:
            return {"fitness": INVALID_PENALTY, "reason": str(exc)}
        ref = make_reference(self.scenario, speed=self.speed)
        r = simulate(ref, self.base.replace(weights=weights), duration=self.duration, abort_error_m=ABORT_ERROR_M,
                     compute_metrics=all_metrics, plant=self.plant, plant_vehicle=self.plant_vehicle)
        duration = float(ref.sim_time if self.duration is None else self.duration)
        if r.aborted or len(r.inputs) == 0:
            done = float(r.t[-1]) / duration if len(r.t) else 0.0
            return {"fitness": DIVERGED_PENALTY * (2.0 - done), "reason": r.aborted, "metrics": r.metrics}
        fit = r.metrics["fitness"] if all_metrics else M.fitness(r.t, r.states, M.reference_states(ref, r.t))
        f = fit + QP_FAILURE_PENALTY * r.qp_failures
        if self.crosstrack_weight > 0:  # only what the cost needs when the metrics are not computed
            ct = (r.metrics["cross_track_integral_m_s"] if all_metrics else float(np.trapezoid(
                M.cross_track(r.states[:, 4:6], M.reference_path(ref, r.t[-1])), r.t)))
            f += self.crosstrack_weight * ct
        if self.steering_rate_weight > 0:
            f += self.steering_rate_weight * M.steering_rate(r.t, r.inputs)[1]
        if not math.isfinite(f):
            return {"fitness": DIVERGED_PENALTY * 2.0, "reason": "non-finite fitness", "metrics": r.metrics}
        return {"fitness": float(f), "metrics": r.metrics}

    def __call__(self, x) -> float:
        return self.evaluate(x, all_metrics=False)["fitness"]


def pso_bounds(specs) -> tuple[list, list]:
    """The PSO bounds: the thesis's (Table 4.2) with ``--bounds NAME=LO..HI`` overrides, NAME one of
    NAMES (``q_Vx`` ... ``r_a``), 0 <= LO < HI finite."""
    lo, hi = list(LOWER), list(UPPER)
    seen = set()
    for spec in specs or []:
        name, sep, rng = str(spec).partition("=")
        a, sep2, b = rng.partition("..")
        name = name.strip()
        if not sep or not sep2 or name not in NAMES:
            raise ParameterError(f"--bounds {spec!r}: expected NAME=LOW..HIGH with NAME one of {', '.join(NAMES)}")
        if name in seen:
            raise ParameterError(f"--bounds: {name} given twice")
        seen.add(name)
        try:
            a, b = float(a), float(b)
        except ValueError:
            raise ParameterError(f"--bounds {spec!r}: LOW and HIGH must be numbers") from None
        if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a < b):
            raise ParameterError(f"--bounds {spec!r}: need finite 0 <= LOW < HIGH")
        k = NAMES.index(name)
        lo[k], hi[k] = a, b
    return lo, hi


def check_cost_weight(w: float, option: str = "--crosstrack-weight") -> float:
    if not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
        raise ParameterError(f"{option} must be a finite number >= 0, got {w}")
    return float(w)


def robust_cost(costs, kappa: float = DEFAULT_KAPPA, tail_fraction: float = DEFAULT_TAIL_FRACTION) -> float:
    """mean(costs) + kappa * (mean of the worst ceil(tail_fraction * M) costs, at least one)."""
    c = np.sort(np.asarray(costs, dtype=float))[::-1]
    k = max(1, math.ceil(tail_fraction * c.size - 1e-12))
    return float(np.mean(c) + kappa * np.mean(c[:k]))


@dataclasses.dataclass(frozen=True)
class RobustFitness(PartedObjective):
    """Picklable robust objective: the cost of every (scenario, plant) pair, part ``j`` =
    scenario ``j // M``, plant ``j % M``; per scenario :func:`robust_cost`, summed over scenarios."""
    scenarios: tuple
    base: ControllerConfig
    plants: tuple                                # PlantConfig per ensemble member
    duration: float | None = None
    speed: float | None = None
    kappa: float = DEFAULT_KAPPA
    tail_fraction: float = DEFAULT_TAIL_FRACTION
    crosstrack_weight: float = 0.0
    steering_rate_weight: float = 0.0

    def __post_init__(self):
        if not self.scenarios or not self.plants:
            raise ParameterError("a robust objective needs at least one scenario and one plant")
        if not (math.isfinite(self.kappa) and self.kappa >= 0):
            raise ParameterError(f"--kappa must be a finite number >= 0, got {self.kappa}")
        if not (0.0 <= self.tail_fraction <= 1.0):
            raise ParameterError(f"--tail-fraction must be in [0, 1], got {self.tail_fraction}")
        check_cost_weight(self.crosstrack_weight)
        check_cost_weight(self.steering_rate_weight, "--steering-rate-weight")

    @property
    def n_parts(self) -> int:
        return len(self.scenarios) * len(self.plants)

    def member(self, j: int) -> ClosedLoopFitness:
        s, p = self.scenarios[j // len(self.plants)], self.plants[j % len(self.plants)]
        return ClosedLoopFitness(s, self.base, duration=self.duration, speed=self.speed,
                                 plant=None if p.is_default else p, crosstrack_weight=self.crosstrack_weight,
                                 steering_rate_weight=self.steering_rate_weight)

    def evaluate_part(self, j: int, x) -> float:
        return self.member(j)(x)

    def combine(self, values) -> float:
        v = np.asarray(values, dtype=float).reshape(len(self.scenarios), len(self.plants))
        return float(sum(robust_cost(row, self.kappa, self.tail_fraction) for row in v))

    def evaluate(self, x, all_metrics: bool = True) -> dict:
        """The fitness and, per (scenario, plant), that closed loop's evaluation."""
        parts = []
        for j in range(self.n_parts):
            r = self.member(j).evaluate(x, all_metrics=all_metrics)
            r.update(scenario=self.scenarios[j // len(self.plants)], plant=self.plants[j % len(self.plants)].label())
            parts.append(r)
        return {"fitness": self.combine([r["fitness"] for r in parts]), "parts": parts}


def weights_yaml(weights: Weights, comment: str = "") -> str:
    """Weights in the controller node's parameter format (loadable by the node and --weights)."""
    doc = {"controller": {"ros__parameters": {"q_diag": [float(v) for v in weights.q],
                                              "r_diag": [float(v) for v in weights.r]}}}
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    return head + yaml.safe_dump(doc, sort_keys=False)


def configure_parser(p):
    from lpv_mpc_av.sim_cli import add_config_arguments, add_plant_arguments
    add_config_arguments(p)
    add_plant_arguments(p)
    p.add_argument("--controller", choices=CONTROLLERS, default="lpv")
    p.add_argument("--plants", metavar="SPEC", default=None,
                   help="robust tuning on a plant ensemble: a YAML file or groups such as "
                        "'linear;cr-st:1,2;linear:mass=0.8..1.2,servo_tau=0..0.1;samples=4;seed=1' (docs/tuning.md); "
                        "replaces --plant/--plant-params")
    p.add_argument("--kappa", type=float, default=DEFAULT_KAPPA,
                   help=f"robust fitness: weight of the worst-case term, mean + kappa * worst (default {DEFAULT_KAPPA:g})")
    p.add_argument("--tail-fraction", type=float, default=DEFAULT_TAIL_FRACTION,
                   help="robust fitness: the worst-case term is the mean of the worst ceil(F * members) costs "
                        "(default 0: the max; 1: the mean)")
    p.add_argument("--crosstrack-weight", type=float, default=0.0, metavar="W",
                   help="add W x the time integral of the cross-track error [m s] to every run's cost (default 0: "
                        "the thesis's fitness, which hardly sees the lateral error of a lane change)")
    p.add_argument("--steering-rate-weight", type=float, default=0.0, metavar="W",
                   help="add W x the time integral of the squared commanded steering rate [rad^2/s] to every run's "
                        "cost (default 0): prices the chatter at the steering-rate limit that a vehicle answering "
                        "harder than the model provokes")
    p.add_argument("--bounds", metavar="NAME=LOW..HIGH", action="append", default=[],
                   help=f"replace the thesis's PSO bounds of one weight (repeatable; names {', '.join(NAMES)}), "
                        "e.g. r_delta=0..3000: on a vehicle answering harder than the model, a steering-increment "
                        "weight far above the thesis's bound of 1 is what stops the chatter (docs/tuning.md)")
    p.add_argument("--initial", metavar="WEIGHTS", action="append", default=[],
                   help="put a particle of the initial swarm at these weights (repeatable): 'preset' (the preset's "
                        "weights, config/controller.yaml's for --preset default), or as --weights; MATLAB's "
                        "InitialSwarmMatrix")
    p.add_argument("--swarm", type=int, default=50, help="swarm size (thesis: 50)")
    p.add_argument("--generations", type=int, default=30, help="generations incl. the initial swarm (thesis: 30)")
    p.add_argument("--seed", type=int, default=0)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    g.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run evaluations on an existing Dask cluster, e.g. tcp://127.0.0.1:8786 (pip extra 'dask')")
    p.add_argument("--duration", type=float, default=None, help="simulated time per evaluation (default: the scenario's)")
    p.add_argument("--out", default=None, help="output directory (default: out/tune/<scenario>-<controller>)")
    p.add_argument("--resume", metavar="DIR", default=None, help="continue an interrupted run in DIR")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run in the output directory")
    p.add_argument("--no-progress", action="store_true")


def make_evaluator(workers: int | None, dask: str | None):
    from lpv_mpc_av.parallel import DaskEvaluator, ProcessPoolEvaluator, SerialEvaluator
    if dask:
        return DaskEvaluator(dask, penalty=DIVERGED_PENALTY * 2)
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        return SerialEvaluator(penalty=DIVERGED_PENALTY * 2)
    # several chunks per worker: diverging runs stop early, so evaluation times vary
    return ProcessPoolEvaluator(workers, penalty=DIVERGED_PENALTY * 2, chunks_per_worker=5)


def tune(args, progress=True):
    from lpv_mpc_av.pso_run import run_pso
    objective, preset, plant = objective_of(args)
    base = objective.base
    if args.generations < 1 or args.swarm < 2:
        raise ParameterError("--generations must be >= 1 and --swarm >= 2")
    robust = isinstance(objective, RobustFitness)
    stem = "+".join(pathlib.Path(s).stem for s in scenarios_of(args))
    stem += "-robust" if getattr(args, "plants", None) else ""
    out = pathlib.Path(args.resume or args.out or f"out/tune/{stem}-{args.controller}")
    problem = {"scenario": args.scenario, "controller": args.controller, "preset": preset,
               "mpc": dataclasses.asdict(base.mpc), "duration": args.duration,
               "fitness": "thesis: sum of trapezoidal integrals of |state error|"}
    if objective.crosstrack_weight:  # absent at 0: old checkpoints resume
        problem["crosstrack_weight"] = objective.crosstrack_weight
    if objective.steering_rate_weight:
        problem["steering_rate_weight"] = objective.steering_rate_weight
    if robust:  # absent otherwise: old checkpoints resume
        problem["plants"] = [dataclasses.asdict(p) for p in objective.plants]
        problem["plants_spec"] = args.plants
        problem["robust"] = {"kappa": objective.kappa, "tail_fraction": objective.tail_fraction,
                             "combine": "per scenario mean + kappa * tail mean over plants, summed"}
        problem["weights_base"] = {"q_diag": list(base.weights.q), "r_diag": list(base.weights.r)}
        problem["vehicle"] = dataclasses.asdict(base.vehicle)
    elif not plant.is_default or objective.plant_vehicle is not None:
        problem["plant"] = plant_fingerprint(plant)
        problem["vehicle_from_plant"] = objective.plant_vehicle is not None
    lower, upper = pso_bounds(getattr(args, "bounds", None))
    if (lower, upper) != (LOWER, UPPER):  # absent with the thesis's bounds: old checkpoints resume
        problem["bounds"] = {"lower": lower, "upper": upper}
    initial = initial_swarm(args, base)
    options = {"initial_swarm": initial} if initial else {}
    t0 = time.perf_counter()
    with make_evaluator(args.workers, args.dask) as ev:
        result = run_pso(objective, lower, upper, swarm_size=args.swarm, max_iterations=args.generations - 1,
                         seed=args.seed, evaluator=ev, out_dir=out, resume=args.resume is not None,
                         overwrite=args.overwrite, names=NAMES, progress=progress, problem=problem, **options)
    best = Weights.from_vector(result.x)
    check = objective.evaluate(result.x)
    comment = (f"PSO-tuned weights: {args.scenario}, {args.controller} ({preset} preset, Np={base.mpc.horizon}, "
               f"Nc={base.mpc.control_horizon}, Ts={base.mpc.ts}), "
               f"{'plants: below' if robust else 'plant ' + plant.label()}\n"
               f"swarm {args.swarm}, {args.generations} generations, seed {args.seed}: fitness {result.f:.6g}, "
               f"{result.n_evals} evaluations in {result.elapsed_s:.1f} s")
    if robust:
        comment += (f"\nrobust: {len(objective.plants)} plants (--plants {args.plants}), per scenario mean + "
                    f"{objective.kappa:g} x worst{'' if not objective.tail_fraction else f' {objective.tail_fraction:g} tail'}")
        (out / "plants.yaml").write_text(yaml.safe_dump(
            {"spec": args.plants, "members": [{"label": p.label(), **dataclasses.asdict(p)} for p in objective.plants]},
            sort_keys=False))
    (out / "weights.yaml").write_text(weights_yaml(best, comment))
    return result, best, check, out, time.perf_counter() - t0


def check_args(args) -> None:
    """ParameterError for a value tune cannot start with (before any work)."""
    from lpv_mpc_av.pso_run import STATE_FILE
    from lpv_mpc_av.sim_cli import check_duration
    check_duration(args.duration)
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers must be a positive integer, got {args.workers}")
    if args.resume is not None:
        d = pathlib.Path(args.resume)
        if not d.is_dir():
            raise ParameterError(f"--resume {d}: no such directory")
        if not (d / STATE_FILE).is_file():
            raise ParameterError(f"--resume {d}: no checkpoint ({STATE_FILE}) to resume; start a new run with --out")


def run(args) -> int:
    from lpv_mpc_av.pso_run import CheckpointMismatch
    try:
        check_args(args)
        result, best, check, out, wall = tune(args, progress=not args.no_progress)
    except (ParameterError, CheckpointMismatch, FileExistsError, ImportError) as exc:
        print(f"lpv-mpc tune: error: {exc}", file=sys.stderr)
        return 2
    except (OSError, TimeoutError) as exc:  # e.g. a dask scheduler that cannot be reached
        where = f" (dask scheduler {args.dask})" if args.dask else ""
        print(f"lpv-mpc tune: error{where}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    m = check.get("metrics") or {}
    objective = objective_of(args)[0]
    print(f"best fitness {result.f:.6g} after {result.n_evals} evaluations ({result.stop_reason}), {wall:.1f} s")
    print(f"Q = diag({', '.join(f'{v:.6g}' for v in best.q)}), R = diag({', '.join(f'{v:.6g}' for v in best.r)})")
    if m:
        print(f"cross-track RMS {m['cross_track_rms_m']:.4f} m, max {m['cross_track_max_m']:.4f} m")
    if isinstance(objective, RobustFitness):
        ref = objective.evaluate(objective.base.weights.vector())
        print("| scenario | plant | fitness, tuned | cross-track max [m], tuned | fitness, preset weights | "
              "cross-track max [m], preset weights |")
        print("|---|---|---:|---:|---:|---:|")
        for a, b in zip(check["parts"], ref["parts"]):
            print(f"| {a['scenario']} | {a['plant']} | {a['fitness']:.4g} | {_ct(a)} | {b['fitness']:.4g} | {_ct(b)} |")
        print(f"preset weights on the same fitness: {ref['fitness']:.6g}")
        print(verdict(result.f, ref["fitness"], "preset's"))
    else:
        thesis = THESIS_WEIGHTS.get(args.scenario)
        whose = "thesis's" if thesis is not None else "preset's"
        ref = objective.evaluate((thesis or objective.base.weights).vector())
        print(f"{whose[:-2]} weights on the same fitness: {ref['fitness']:.6g}")
        print(verdict(result.f, ref["fitness"], whose))
    print(f"wrote {out / 'weights.yaml'}, {out / 'history.csv'}, {out / 'convergence.png'}, {out / 'state.json'}")
    return 0


def verdict(tuned: float, reference: float, whose: str) -> str:
    """One line: did the tuned weights beat the ``whose`` ("thesis's", "preset's") weights?"""
    if tuned > reference:
        return (f"WORSE: the tuned weights ({tuned:.6g}) are worse than the {whose} ({reference:.6g}) on the same "
                f"fitness: keep the {whose} weights, or tune longer (--swarm, --generations) or with "
                f"--initial preset")
    return f"better: the tuned weights ({tuned:.6g}) beat the {whose} ({reference:.6g}) on the same fitness"


def initial_swarm(args, base: ControllerConfig) -> list:
    """The --initial weight vectors (inside the PSO bounds), as lists."""
    from av_foundation.params import load_weights
    rows = []
    lower, upper = pso_bounds(getattr(args, "bounds", None))
    for spec in getattr(args, "initial", None) or []:
        w = base.weights if spec == "preset" else load_weights(spec, scenarios_of(args)[0])
        v = w.vector()
        bad = [n for n, x, lo, hi in zip(NAMES, v, lower, upper) if not lo <= x <= hi]
        if bad:
            raise ParameterError(f"--initial {spec}: {', '.join(bad)} outside the PSO bounds {lower}..{upper}")
        rows.append([float(x) for x in v])
    if len(rows) > args.swarm:
        raise ParameterError(f"--initial: {len(rows)} points but --swarm {args.swarm}")
    return rows


def _ct(part: dict) -> str:
    m = part.get("metrics") or {}
    v = m.get("cross_track_max_m")
    return "-" if v is None else f"{v:.3f}" + (" (aborted)" if part.get("reason") else "")


def plant_fingerprint(plant: PlantConfig) -> dict:
    """The plant's fields, without the scaling fields at their defaults (checkpoints written before
    those fields existed still resume)."""
    d = dataclasses.asdict(plant)
    for key in ("mass_scale", "inertia_scale", "cornering_scale"):
        if d[key] == 1.0:
            del d[key]
    return d


def scenarios_of(args) -> list:
    sc = [s.strip() for s in str(args.scenario).split(",")]
    if not all(sc) or len(set(sc)) != len(sc):
        raise ParameterError(f"--scenario {args.scenario!r}: a scenario or a comma-separated list of distinct ones")
    return sc


def objective_of(args):
    """(ClosedLoopFitness or RobustFitness, preset, PlantConfig) of tune's command-line options."""
    from lpv_mpc_av.sim_cli import THESIS_SCENARIOS, build_config, build_plant
    scenarios = scenarios_of(args)
    plants_spec = getattr(args, "plants", None)
    if len(scenarios) > 1 or plants_spec:
        from lpv_mpc_av.ensemble import parse_ensemble
        if plants_spec and (args.plant or args.plant_params or args.vehicle_from_plant):
            raise ParameterError("--plants replaces --plant, --plant-params and --vehicle-from-plant "
                                 "(the controller keeps its own model)")
        one = argparse.Namespace(**vars(args))
        one.scenario = scenarios[0]
        if one.preset == "auto":
            one.preset = "thesis" if all(s in THESIS_SCENARIOS for s in scenarios) else "default"
        base, preset = build_config(one, args.controller)
        plant, base, _ = build_plant(one, base)
        plants = parse_ensemble(plants_spec).members if plants_spec else (plant,)
        objective = RobustFitness(tuple(scenarios), base, plants, duration=args.duration, speed=args.speed,
                                  crosstrack_weight=getattr(args, "crosstrack_weight", 0.0),
                                  steering_rate_weight=getattr(args, "steering_rate_weight", 0.0),
                                  kappa=getattr(args, "kappa", DEFAULT_KAPPA),
                                  tail_fraction=getattr(args, "tail_fraction", DEFAULT_TAIL_FRACTION))
        return objective, preset, plant
    base, preset = build_config(args, args.controller)
    plant, base, plant_vehicle = build_plant(args, base)
    objective = ClosedLoopFitness(args.scenario, base, duration=args.duration, speed=args.speed,
                                  plant=None if plant.is_default else plant, plant_vehicle=plant_vehicle,
                                  crosstrack_weight=getattr(args, "crosstrack_weight", 0.0),
                                  steering_rate_weight=getattr(args, "steering_rate_weight", 0.0))
    return objective, preset, plant
