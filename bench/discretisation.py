"""The prediction's discretisation (euler | rk4 | zoh): closed-loop tracking and step time (not a
test: prints figures; docs/measurements.md holds them).

Part 1 runs each scenario with each discretisation through :func:`lpv_mpc_av.sim.simulate`, the
loop of ``lpv-mpc sim --preset default --discretisation D`` (config/controller.yaml: Np = 30,
Nc = 15, its weights; only the discretisation changes), and prints cross-track RMS / max, the
closed-loop fitness, the QP failures and the largest one-step prediction error of Vy and the yaw
rate (the MPC's x_pred[1] against the plant's next state). Part 2 times the controller step on one scenario,
interleaved: ``--rounds`` rounds, each running every discretisation once, so a slow spell of the
machine falls on all of them; it prints the median, p90 and p99 step over all rounds, the median
time outside OSQP's solve (model, condensing, QP assembly, data update, plan: what the
discretisation changes) and OSQP's iterations, with ratios to euler's. Part 3 times the compiled
kernels alone (``model_kernels.lpv_model``: scheduling and model; ``kernels.step_assemble``: model,
condensing and QP assembly) at one state of the timing scenario, the minimum over 15 interleaved
repetitions of 300 calls (the least disturbed by the machine's other load).
``--measurements`` also writes what it prints into docs/measurements.md (block discretisation).
Usage: python bench/discretisation.py [--scenarios ramp,parabola,u_shape,lane_change]
       [--discretisations euler,rk4,zoh] [--controller lpv] [--rounds 3] [--timing-scenario u_shape] [--measurements]
"""
import argparse
import dataclasses
import os
import platform
import sys

import numpy as np

from av_foundation.params import default_controller_config, load_weights
from lpv_mpc_av.sim import simulate
from av_foundation.references import make_reference
from lpv_mpc_av.tools.doc_blocks import bench_command, recorded


def config(controller, disc, weights, scenario):
    cfg = default_controller_config().replace(formulation=controller)
    if weights:
        cfg = cfg.replace(weights=load_weights(weights, scenario))
    return cfg.replace(mpc=dataclasses.replace(cfg.mpc, discretisation=disc))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="ramp,parabola,u_shape,lane_change")
    ap.add_argument("--discretisations", default="euler,rk4,zoh")
    ap.add_argument("--controller", default="lpv")
    ap.add_argument("--weights", default=None, help="as lpv-mpc sim --weights (default: config/controller.yaml's)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds (0: no timing)")
    ap.add_argument("--timing-scenario", default="u_shape")
    ap.add_argument("--kernels", type=int, default=15, help="repetitions of the kernel timing (0: none)")
    ap.add_argument("--measurements", action="store_true", help="also write the tables into docs/measurements.md")
    args = ap.parse_args()
    with recorded("discretisation", bench_command("bench/discretisation.py", sys.argv[1:]), args.measurements):
        report(args)


def report(args):
    discs = [d.strip() for d in args.discretisations.split(",") if d.strip()]
    from lpv_mpc_controller import kernels
    cfg0 = config(args.controller, discs[0], args.weights, args.timing_scenario)
    print(f"# discretisation, {args.controller}, Np = {cfg0.mpc.horizon}, Nc = {cfg0.mpc.control_horizon}, "
          f"Ts = {cfg0.mpc.ts}, weights {args.weights or 'config/controller.yaml'}; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"kernels: {'numba' if kernels.AVAILABLE else 'numpy'}")
    if args.scenarios:
        print("\n| scenario | discretisation | cross-track RMS [m] | cross-track max [m] | fitness | QP failures "
              "| one-step error max: Vy [m/s], yaw rate [rad/s] | outcome |")
        print("|---|---|---:|---:|---:|---:|---:|---|")
        for sc in args.scenarios.split(","):
            for d in discs:
                r, preds = run_recording_predictions(make_reference(sc), config(args.controller, d, args.weights, sc))
                m = r.metrics
                err = np.array([np.abs(p[1] - r.states[k + 1]) for k, p in enumerate(preds)
                                if p is not None and k + 1 < len(r.states)])
                e = err.max(axis=0) if len(err) else np.full(6, np.nan)
                print(f"| {sc} | {d} | {m['cross_track_rms_m']:.4f} | {m['cross_track_max_m']:.4f} | "
                      f"{m['fitness']:.3f} | {m['qp_failures']} | {e[1]:.1e}, {e[3]:.1e} | "
                      f"{r.aborted or 'completed'} |", flush=True)
    if args.rounds > 0:
        timing(args, discs)
    if args.kernels > 0 and args.controller in ("lpv", "lpv-thesis"):
        kernel_timing(args, discs)


def run_recording_predictions(ref, cfg):
    """simulate() and each step's predicted trajectory (None for a refused step)."""
    from lpv_mpc_controller import core as core_mod
    preds = []
    orig = core_mod.ControllerCore.compute

    def spy(self, *a, **k):
        cmd = orig(self, *a, **k)
        preds.append(None if cmd.result is None else cmd.result.x_pred.copy())
        return cmd
    core_mod.ControllerCore.compute = spy
    try:
        r = simulate(ref, cfg)
    finally:
        core_mod.ControllerCore.compute = orig
    return r, preds


def kernel_timing(args, discs):
    import time
    from lpv_mpc_controller import kernels, model_kernels
    from lpv_mpc_controller.mpc import MPC
    from lpv_mpc_controller.core import ControllerCore
    from reference_publisher.sampling import sample_waypoints
    cfg = config(args.controller, discs[0], args.weights, args.timing_scenario)
    ref = make_reference(args.timing_scenario)
    core = ControllerCore(cfg)
    wp = sample_waypoints(ref, 0, 4000, cfg.mpc.ts_ns)
    x = ref.initial_state()
    for k in range(900):  # 45 s into the scenario (the U-shape is in its turn from 40 s)
        cmd = core.compute(k * cfg.mpc.ts_ns, x, wp)
        x = cmd.result.x_pred[1]
    x0, u0, href = x, core.u_prev.copy(), cmd.ref
    ms = {}
    for d in discs:
        m = MPC(config(args.controller, d, args.weights, args.timing_scenario))
        m.step(x0, u0, href)
        ms[d] = m
    best = {d: [np.inf, np.inf] for d in discs}
    code = ms[discs[0]].form.kernel_code
    heading = ms[discs[0]].form.heading
    for _ in range(args.kernels):
        for d, m in ms.items():
            ws, px, pu, du = m.ws, m.prev_x_pred, m.prev_u_plan, m.prev_du
            t = time.perf_counter()
            for _ in range(300):
                model_kernels.lpv_model(ws.f, ws.i, x0, u0, px, pu, True, heading)
            best[d][0] = min(best[d][0], (time.perf_counter() - t) / 300)
            t = time.perf_counter()
            for _ in range(300):
                kernels.step_assemble(ws.f, ws.i, x0, u0, href, px, pu, du, True, code)
            best[d][1] = min(best[d][1], (time.perf_counter() - t) / 300)
    print(f"\ncompiled kernels, {args.timing_scenario} at t = 45 s, minimum of {args.kernels} x 300 calls")
    print("| discretisation | lpv_model [us] | step_assemble [us] | step_assemble / euler's |")
    print("|---|---:|---:|---:|")
    for d in discs:
        print(f"| {d} | {best[d][0] * 1e6:.1f} | {best[d][1] * 1e6:.1f} | {best[d][1] / best[discs[0]][1]:.2f} |")


def timing(args, discs):
    steps = {d: [] for d in discs}
    outside = {d: [] for d in discs}
    iters = {d: [] for d in discs}
    ref = make_reference(args.timing_scenario)
    for _ in range(args.rounds):
        for d in discs:
            r = simulate(ref, config(args.controller, d, args.weights, args.timing_scenario), compute_metrics=False)
            steps[d].append(np.asarray(r.step_s) * 1e3)
            outside[d].append((np.asarray(r.step_s) - np.asarray(r.qp_solve_s)) * 1e6)
            iters[d].append(np.asarray(r.qp_iter))
    print(f"\nstep time, {args.timing_scenario}, {args.rounds} interleaved rounds")
    print("| discretisation | steps | step median [ms] | p90 [ms] | p99 [ms] | median / euler's | p90 / euler's | "
          "p99 / euler's | outside the solve, median [us] | / euler's | OSQP iterations, median |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    base = np.concatenate(steps[discs[0]])
    base_out = np.median(np.concatenate(outside[discs[0]]))
    for d in discs:
        s = np.concatenate(steps[d])
        o = np.median(np.concatenate(outside[d]))
        q = [np.percentile(s, p) / np.percentile(base, p) for p in (50, 90, 99)]
        print(f"| {d} | {len(s)} | {np.median(s):.3f} | {np.percentile(s, 90):.3f} | {np.percentile(s, 99):.3f} | "
              f"{q[0]:.2f} | {q[1]:.2f} | {q[2]:.2f} | {o:.1f} | {o / base_out:.2f} | "
              f"{np.median(np.concatenate(iters[d])):.0f} |")


if __name__ == "__main__":
    main()
