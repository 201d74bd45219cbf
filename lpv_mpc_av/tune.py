"""``lpv-mpc tune``: PSO tuning of diag(Q) and diag(R), as in the thesis (section 4.4, Table 4.2).

Each fitness evaluation is one ROS-free closed-loop simulation (:func:`lpv_mpc_av.sim.simulate`);
the fitness is the thesis's: the trapezoidal time integral of the absolute error of all six states.
Runs that cannot be scored get a finite penalty instead (documented here and in the README):

- the closed loop diverges (more than ``ABORT_ERROR_M`` = 25 m off the reference: such weights are
  hopeless, and stopping early saves tuning time) or leaves the model's domain (Vx below 0.5 m/s):
  ``DIVERGED_PENALTY * (2 - completed fraction)``, so a run that lasted longer ranks better;
- QP failures (answered by the fallback plan): ``QP_FAILURE_PENALTY`` added per failure;
- weights the controller refuses (e.g. all of Q zero): ``INVALID_PENALTY``.

``--generations 30`` with ``--swarm 50`` is the thesis setting: 30 generations of 50 evaluations
(the initial swarm is generation 1), 1,500 closed-loop runs.
"""
from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import sys
import time

import yaml

from lpv_mpc_av.params import (CONTROLLERS, Q_NAMES, R_NAMES, ControllerConfig, ParameterError, PlantConfig,
                               VehicleParams, Weights, THESIS_WEIGHTS)

LOWER = [0.0] * 8
UPPER = [50.0, 10.0, 10.0, 10.0, 100.0, 100.0, 1.0, 10.0]  # SPEC.md (thesis Table 4.2)
NAMES = [f"q_{n}" for n in Q_NAMES] + [f"r_{n}" for n in R_NAMES]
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

    def evaluate(self, x, all_metrics: bool = True) -> dict:
        """Fitness of one closed loop (and, with ``all_metrics``, every metric of lpv-mpc sim)."""
        from lpv_mpc_av import metrics as M
        from lpv_mpc_av.sim import simulate
        from reference_publisher.references import make_reference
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
        if not math.isfinite(f):
            return {"fitness": DIVERGED_PENALTY * 2.0, "reason": "non-finite fitness", "metrics": r.metrics}
        return {"fitness": float(f), "metrics": r.metrics}

    def __call__(self, x) -> float:
        return self.evaluate(x, all_metrics=False)["fitness"]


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
    out = pathlib.Path(args.resume or args.out or f"out/tune/{pathlib.Path(args.scenario).stem}-{args.controller}")
    problem = {"scenario": args.scenario, "controller": args.controller, "preset": preset,
               "mpc": dataclasses.asdict(base.mpc), "duration": args.duration,
               "fitness": "thesis: sum of trapezoidal integrals of |state error|"}
    if not plant.is_default or objective.plant_vehicle is not None:  # absent by default: old checkpoints resume
        problem["plant"] = dataclasses.asdict(plant)
        problem["vehicle_from_plant"] = objective.plant_vehicle is not None
    t0 = time.perf_counter()
    with make_evaluator(args.workers, args.dask) as ev:
        result = run_pso(objective, LOWER, UPPER, swarm_size=args.swarm, max_iterations=args.generations - 1,
                         seed=args.seed, evaluator=ev, out_dir=out, resume=args.resume is not None,
                         overwrite=args.overwrite, names=NAMES, progress=progress, problem=problem)
    best = Weights.from_vector(result.x)
    check = objective.evaluate(result.x)
    comment = (f"PSO-tuned weights: {args.scenario}, {args.controller} ({preset} preset, Np={base.mpc.horizon}, "
               f"Nc={base.mpc.control_horizon}, Ts={base.mpc.ts}), plant {plant.label()}\n"
               f"swarm {args.swarm}, {args.generations} generations, seed {args.seed}: fitness {result.f:.6g}, "
               f"{result.n_evals} evaluations in {result.elapsed_s:.1f} s")
    (out / "weights.yaml").write_text(weights_yaml(best, comment))
    return result, best, check, out, time.perf_counter() - t0


def run(args) -> int:
    from lpv_mpc_av.pso_run import CheckpointMismatch
    try:
        result, best, check, out, wall = tune(args, progress=not args.no_progress)
    except (ParameterError, CheckpointMismatch, FileExistsError, ImportError) as exc:
        print(f"lpv-mpc tune: error: {exc}", file=sys.stderr)
        return 2
    m = check.get("metrics") or {}
    print(f"best fitness {result.f:.6g} after {result.n_evals} evaluations ({result.stop_reason}), {wall:.1f} s")
    print(f"Q = diag({', '.join(f'{v:.6g}' for v in best.q)}), R = diag({', '.join(f'{v:.6g}' for v in best.r)})")
    if m:
        print(f"cross-track RMS {m['cross_track_rms_m']:.4f} m, max {m['cross_track_max_m']:.4f} m")
    thesis = THESIS_WEIGHTS.get(args.scenario)
    if thesis is not None:
        ref = objective_of(args)[0].evaluate(thesis.vector())
        print(f"thesis weights on the same fitness: {ref['fitness']:.6g}")
    print(f"wrote {out / 'weights.yaml'}, {out / 'history.csv'}, {out / 'convergence.png'}, {out / 'state.json'}")
    return 0


def objective_of(args):
    """(ClosedLoopFitness, preset, PlantConfig) of tune's command-line options."""
    from lpv_mpc_av.sim_cli import build_config, build_plant
    base, preset = build_config(args, args.controller)
    plant, base, plant_vehicle = build_plant(args, base)
    objective = ClosedLoopFitness(args.scenario, base, duration=args.duration, speed=args.speed,
                                  plant=None if plant.is_default else plant, plant_vehicle=plant_vehicle)
    return objective, preset, plant
