"""Controller step latency per formulation, horizon and solver variant (not a test: prints figures).

For each controller, horizon setting (``Np`` for Np = Nc, or ``Np/Nc``), solver variant and QP
solver, runs the closed loop on a scenario (default the U-shape, Ts 0.05 s; ``--preset thesis``:
the thesis weights of the scenario, ``default``: config/controller.yaml, both with the horizon
replaced) and prints these tables:

1. the tail (wall clock): the MPC step (``MPCResult.step_s``: model, condensing, the QP solver's
   update and solve, plan) and the whole control period (``ControllerCore.compute``: input checks, heading continuity,
   delay prediction, horizon reference sampling, the step, the command) side by side, each as
   median, p90, p99, max and p99 / median; the horizon reference sampling alone (median, p99);
   the solver's iterations (p50, p99, max); and the closed loop's cross-track RMS / max;
2. the same tail in the thread's CPU time (``time.thread_time``), which does not count the time the
   process was preempted: on a shared machine the wall-clock p99 is often the scheduler's;
3. the step against the QP solver: median step next to the solver's own solve and update time,
   the median time spent outside the solver and the solver's share of the step (median, p99);
4. with more than one QP solver (``--qp-solver osqp,daqp``, the default: both, each cell run on
   each solver in turn), each solver against OSQP in the same run: the ratio of the step's median,
   p99 and max (wall clock and CPU), iterations and cross-track of both.

Cells are every combination of ``--scenario`` (comma-separated, e.g. ``u_shape,lane_change``),
``--preset`` (``thesis,default``: both weights), controller, horizon, variant and QP solver;
``--quick`` runs 20 s closed loops.

``--repeat R`` runs every cell R times, interleaved (cell 1, cell 2, ..., cell 1, ...), and pools
the samples, so that a noisy spell of the machine hits every variant alike: compare variants by
their ratios within one run. Variants (``--variants``, ``;``-separated) are ``base`` or
comma-separated MPCSettings overrides, e.g. ``osqp_rho=0.01,slack_weight=1e3``.
Targets: lpv, Np 10 (2-core machine): median <= 0.2 ms, p99 <= 0.5 ms; lpv, Np 30/15, U-shape:
step p99 <= 2x its median. ``LPV_MPC_KERNELS=numpy`` measures the numpy reference paths instead of
the compiled kernels.
``--measurements`` also writes the printed tables, after the command, into docs/measurements.md
between ``<!-- step_latency:begin -->`` and ``<!-- step_latency:end -->``.
Usage: python bench/step_latency.py [--duration 60 | --quick] [--scenario u_shape,lane_change]
       [--controllers lpv,nmpc] [--horizons 10,20,40,30/15] [--preset thesis,default]
       [--variants "base;osqp_rho=0.1"] [--qp-solver osqp,daqp] [--repeat 3] [--measurements]
"""
import argparse
import dataclasses
import os
import platform
import sys
import time

import numpy as np

from av_foundation.params import CONTROLLERS, QP_SOLVERS, default_controller_config, thesis_preset
from lpv_mpc_av.sim import simulate
from av_foundation.references import double_lane_change, make_reference
from lpv_mpc_av.tools.doc_blocks import bench_command, recorded


QUICK_S = 20.0  # --quick: closed-loop duration [s]


def parse_horizon(spec):
    n, _, nc = spec.partition("/")
    return int(n), int(nc or n)


def parse_variant(spec, mpc):
    if spec.strip() in ("", "base"):
        return {}
    out = {}
    for item in spec.split(","):
        k, _, v = item.partition("=")
        k = k.strip()
        out[k] = type(getattr(mpc, k))(float(v)) if isinstance(getattr(mpc, k), (int, float)) else v
    return out


def config(preset, scenario, controller, n, nc, overrides):
    cfg = thesis_preset(scenario, controller) if preset == "thesis" else dataclasses.replace(
        default_controller_config(), formulation=controller)
    return cfg.replace(mpc=dataclasses.replace(cfg.mpc, horizon=n, control_horizon=nc, **overrides))


def run_cell(ref, cfg, duration):
    """One closed loop; per step: the MPC step, the whole period, the reference sampling [s],
    OSQP's iterations, solve and update time."""
    from lpv_mpc_controller import core as core_mod
    from lpv_mpc_controller.path_following import PathFollower
    from lpv_mpc_controller.mpc import MPC
    rec = {k: [] for k in ("step", "period", "ref", "iter", "solve", "update", "nqp", "step_cpu", "period_cpu")}
    ref_t = [0.0]
    cpu_t = [0]
    orig, href, pref = core_mod.ControllerCore.compute, core_mod.horizon_reference, PathFollower.horizon_reference
    mstep = MPC.step

    def cpu_step(self, *a, **k):
        t = time.thread_time_ns()
        out = mstep(self, *a, **k)
        cpu_t[0] = time.thread_time_ns() - t
        return out

    def timed(fn):
        def wrapper(*a, **k):
            t = time.perf_counter()
            out = fn(*a, **k)
            ref_t[0] += time.perf_counter() - t
            return out
        return wrapper

    def spy(self, *a, **k):
        ref_t[0] = 0.0
        c = time.thread_time_ns()
        t = time.perf_counter()
        cmd = orig(self, *a, **k)
        period = time.perf_counter() - t
        period_cpu = (time.thread_time_ns() - c) * 1e-9
        if cmd.result is not None:
            r = cmd.result
            for key, v in (("step", r.step_s), ("period", period), ("ref", ref_t[0]), ("iter", r.qp_iterations),
                           ("solve", r.qp_solve_s), ("update", r.qp_update_s), ("nqp", r.n_qp),
                           ("step_cpu", cpu_t[0] * 1e-9), ("period_cpu", period_cpu)):
                rec[key].append(v)
        return cmd
    core_mod.ControllerCore.compute = spy
    MPC.step = cpu_step
    core_mod.horizon_reference = timed(href)
    PathFollower.horizon_reference = timed(pref)
    try:
        r = simulate(ref, cfg, duration=duration)
    finally:
        core_mod.ControllerCore.compute = orig
        MPC.step = mstep
        core_mod.horizon_reference = href
        PathFollower.horizon_reference = pref
    return r, {k: np.array(v, dtype=float) for k, v in rec.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="u_shape", help="one or more (comma-separated): u_shape, lane_change, ...")
    ap.add_argument("--duration", type=float, default=None, help="default: the scenario's")
    ap.add_argument("--quick", action="store_true", help=f"closed loops of {QUICK_S:g} s (unless --duration)")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--horizons", default="10,20,40,30/15")
    ap.add_argument("--preset", default="thesis", help="thesis, default, or both: thesis,default")
    ap.add_argument("--variants", default="base")
    ap.add_argument("--qp-solver", default=",".join(QP_SOLVERS),
                    help="QP solvers to run, interleaved (comma-separated; default: all, osqp,daqp)")
    ap.add_argument("--repeat", type=int, default=1, help="interleaved repetitions, samples pooled")
    ap.add_argument("--measurements", action="store_true",
                    help="also write the tables into docs/measurements.md (block step_latency)")
    args = ap.parse_args()
    for opt, given, allowed in (("--preset", args.preset, ("thesis", "default")),
                                ("--qp-solver", args.qp_solver, QP_SOLVERS)):
        bad = [v for v in given.split(",") if v not in allowed]
        if bad:
            ap.error(f"{opt}: {', '.join(bad)} not one of {', '.join(allowed)}")
    if args.quick and args.duration is None:
        args.duration = QUICK_S
    with recorded("step_latency", bench_command("bench/step_latency.py", sys.argv[1:]), args.measurements):
        report(args)


def report(args):
    from lpv_mpc_controller import kernels
    cells = [(sc, pr, c, parse_horizon(h), v, q) for sc in args.scenario.split(",") for pr in args.preset.split(",")
             for c in args.controllers.split(",") for h in args.horizons.split(",")
             for v in args.variants.split(";") for q in args.qp_solver.split(",")]
    pooled = {cell: None for cell in cells}
    results = {}
    for _ in range(args.repeat):
        for cell in cells:  # interleaved: a slow spell of the machine hits every cell (and solver) alike
            sc, preset, name, (n, nc), variant, solver = cell
            ref = double_lane_change() if sc == "lane_change" else make_reference(sc)
            over = dict(parse_variant(variant, thesis_preset(sc).mpc), qp_solver=solver)
            cfg = config(preset, sc, name, n, nc, over)
            r, rec = run_cell(ref, cfg, args.duration)
            results[cell] = r
            pooled[cell] = rec if pooled[cell] is None else {k: np.concatenate([pooled[cell][k], v])
                                                             for k, v in rec.items()}
    print(f"# step latency, {args.scenario}, {args.preset} weights, {args.repeat} interleaved run(s) per cell, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, "
          f"kernels: {'numba' if kernels.AVAILABLE else 'numpy'}")
    print()
    print("| scenario | weights | controller | Np/Nc | variant | QP solver | steps | step median / p90 / p99 / max [ms] | "
          "step p99/median | period median / p90 / p99 / max [ms] | period p99/median | reference median / p99 [ms] | "
          "QP iterations p50 / p99 / max | cross-track RMS / max [m] |")
    print("|---|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")

    def stats(v):
        p = np.percentile(v, (50, 90, 99))
        return f"{p[0]:.3f} / {p[1]:.3f} / {p[2]:.3f} / {v.max():.3f}", f"{p[2] / p[0]:.2f}"

    def label(cell):
        sc, preset, name, (n, nc), variant, solver = cell
        return f"{sc} | {preset} | {name} | {n}/{nc} | {variant} | {solver}"
    for cell in cells:
        rec, r = pooled[cell], results[cell]
        st, per, rf = rec["step"] * 1e3, rec["period"] * 1e3, rec["ref"] * 1e3
        it = rec["iter"]
        note = f" (stopped: {r.aborted.split(':')[0]})" if r.aborted else ""
        (s_txt, s_ratio), (p_txt, p_ratio) = stats(st), stats(per)
        m = r.metrics
        print(f"| {label(cell)}{note} | {len(st)} | {s_txt} | {s_ratio} | {p_txt} | {p_ratio} | "
              f"{np.median(rf):.3f} / {np.percentile(rf, 99):.3f} | "
              f"{np.median(it):.0f} / {np.percentile(it, 99):.0f} / {it.max():.0f} | "
              f"{m['cross_track_rms_m']:.4f} / {m['cross_track_max_m']:.4f} |", flush=True)
    print()
    print("CPU time of the thread (time.thread_time: the time the process was preempted is not counted, "
          "so a busy machine does not make a tail)")
    print()
    print("| scenario | weights | controller | Np/Nc | variant | QP solver | step CPU median / p90 / p99 / max [ms] | "
          "step CPU p99/median | period CPU median / p90 / p99 / max [ms] | period CPU p99/median |")
    print("|---|---|---|---|---|---|---:|---:|---:|---:|")
    for cell in cells:
        rec = pooled[cell]
        (s_txt, s_ratio), (p_txt, p_ratio) = stats(rec["step_cpu"] * 1e3), stats(rec["period_cpu"] * 1e3)
        print(f"| {label(cell)} | {s_txt} | {s_ratio} | {p_txt} | {p_ratio} |")
    print()
    print("The step against the solver (solve: the solver's own solve time; update: its data update, OSQP's "
          "with the KKT refactorisation, DAQP's with the Cholesky factorisation of H and the rows' transform)")
    print()
    print("| scenario | weights | controller | Np/Nc | variant | QP solver | step median [ms] | solve median [ms] | "
          "update median [ms] | outside the solver median [us] | solver share of the step: median, p99 | "
          "QPs per step |")
    print("|---|---|---|---|---|---|---:|---:|---:|---:|---:|---:|")
    for cell in cells:
        rec = pooled[cell]
        st, so, up = rec["step"] * 1e3, rec["solve"] * 1e3, rec["update"] * 1e3
        share = (so + up) / st
        print(f"| {label(cell)} | {np.median(st):.3f} | {np.median(so):.3f} | {np.median(up):.3f} | "
              f"{np.median(st - so - up) * 1e3:.1f} | {np.median(share):.2f}, {np.percentile(share, 99):.2f} | "
              f"{np.mean(rec['nqp']):.2f} |")
    solvers = args.qp_solver.split(",")
    if "osqp" in solvers and len(solvers) > 1:
        solver_ratios(cells, pooled, results, [q for q in solvers if q != "osqp"])


def solver_ratios(cells, pooled, results, others):
    """Each solver against OSQP in the same run: the ratio of step median, p99 and max (wall and
    CPU), and the plans' difference."""
    print()
    print("Solver against OSQP, measured in the same run (interleaved): ratio of the step's median / p99 / max")
    print()
    print("| scenario | weights | controller | Np/Nc | variant | solver / osqp | wall median / p99 / max | "
          "CPU median / p99 / max | iterations median: solver, osqp | cross-track max [m]: solver, osqp |")
    print("|---|---|---|---|---|---|---:|---:|---:|---:|")
    for cell in cells:
        if cell[-1] != "osqp":
            continue
        base = pooled[cell]
        for q in others:
            other = cell[:-1] + (q,)
            rec = pooled[other]

            def ratio(key):
                a, b = rec[key], base[key]
                return " / ".join(f"{f(a) / f(b):.2f}" for f in (np.median, lambda v: np.percentile(v, 99), np.max))
            sc, preset, name, (n, nc), variant, _ = cell
            print(f"| {sc} | {preset} | {name} | {n}/{nc} | {variant} | {q} / osqp | {ratio('step')} | "
                  f"{ratio('step_cpu')} | {np.median(rec['iter']):.0f}, {np.median(base['iter']):.0f} | "
                  f"{results[other].metrics['cross_track_max_m']:.4f}, {results[cell].metrics['cross_track_max_m']:.4f} |")


if __name__ == "__main__":
    main()
