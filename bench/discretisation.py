"""The prediction's discretisation (euler | rk4 | zoh): closed-loop tracking and step time (not a
test: prints figures; docs/prediction.md quotes them).

Part 1 runs each scenario with each discretisation through :func:`lpv_mpc_av.sim.simulate`, the
loop of ``lpv-mpc sim --preset default --discretisation D`` (config/controller.yaml: Np = 30,
Nc = 15, its weights; only the discretisation changes), and prints cross-track RMS / max, the
closed-loop fitness and the QP failures. Part 2 times the controller step on one scenario,
interleaved: ``--rounds`` rounds, each running every discretisation once, so a slow spell of the
machine falls on all of them; it prints the median and p99 step over all rounds and their ratios
to euler's.
Usage: python bench/discretisation.py [--scenarios ramp,parabola,u_shape,lane_change]
       [--discretisations euler,rk4,zoh] [--controller lpv] [--rounds 3] [--timing-scenario u_shape]
"""
import argparse
import dataclasses
import os
import platform

import numpy as np

from lpv_mpc_av.params import default_controller_config, load_weights
from lpv_mpc_av.sim import simulate
from reference_publisher.references import make_reference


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
    args = ap.parse_args()
    discs = [d.strip() for d in args.discretisations.split(",") if d.strip()]
    from lpv_mpc_controller import kernels
    cfg0 = config(args.controller, discs[0], args.weights, args.timing_scenario)
    print(f"# discretisation, {args.controller}, Np = {cfg0.mpc.horizon}, Nc = {cfg0.mpc.control_horizon}, "
          f"Ts = {cfg0.mpc.ts}, weights {args.weights or 'config/controller.yaml'}; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"kernels: {'numba' if kernels.AVAILABLE else 'numpy'}")
    if args.scenarios:
        print("\n| scenario | discretisation | cross-track RMS [m] | cross-track max [m] | fitness | QP failures "
              "| outcome |")
        print("|---|---|---:|---:|---:|---:|---|")
        for sc in args.scenarios.split(","):
            for d in discs:
                r = simulate(make_reference(sc), config(args.controller, d, args.weights, sc))
                m = r.metrics
                print(f"| {sc} | {d} | {m['cross_track_rms_m']:.4f} | {m['cross_track_max_m']:.4f} | "
                      f"{m['fitness']:.3f} | {m['qp_failures']} | {r.aborted or 'completed'} |", flush=True)
    if args.rounds <= 0:
        return
    steps = {d: [] for d in discs}
    ref = make_reference(args.timing_scenario)
    for _ in range(args.rounds):
        for d in discs:
            r = simulate(ref, config(args.controller, d, args.weights, args.timing_scenario), compute_metrics=False)
            steps[d].append(np.asarray(r.step_s) * 1e3)
    print(f"\nstep time, {args.timing_scenario}, {args.rounds} interleaved rounds")
    print("| discretisation | steps | step median [ms] | step p99 [ms] | median / euler's | p99 / euler's |")
    print("|---|---:|---:|---:|---:|---:|")
    base = np.concatenate(steps[discs[0]])
    for d in discs:
        s = np.concatenate(steps[d])
        print(f"| {d} | {len(s)} | {np.median(s):.3f} | {np.percentile(s, 99):.3f} | "
              f"{np.median(s) / np.median(base):.2f} | {np.percentile(s, 99) / np.percentile(base, 99):.2f} |")


if __name__ == "__main__":
    main()
