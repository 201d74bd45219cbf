"""Controller step latency per formulation and horizon (not a test: prints figures).

For each controller and horizon Np = Nc in (10, 20, 40), runs the U-shape closed loop (thesis
weights, Ts 0.05 s) and prints the median and p99 of the whole controller step (model evaluation,
condensing, OSQP update, solve) next to OSQP's own solve time and its update time (data update with
KKT refactorisation) measured in the same run, and the median time spent outside OSQP (model,
condensing, QP assembly, plan, Python calls). "step / solve" is the ratio of the two medians;
the per-step ratio pairs each step with its own solve, so a slow spell of the machine during
part of the run, which slows both, does not move it. Targets (lpv, Np 10, 2-core machine): median
<= 0.2 ms, p99 <= 0.5 ms, whole step <= 2.5x OSQP's solve time; nmpc median <= 1 ms.
``LPV_MPC_KERNELS=numpy`` measures the numpy reference path instead of the compiled kernels.
Usage: python bench/step_latency.py [--duration 60] [--controllers lpv,nmpc] [--horizons 10,20,40]
"""
import argparse
import dataclasses
import os
import platform

import numpy as np

from lpv_mpc_av.params import CONTROLLERS, thesis_preset
from lpv_mpc_av.sim import simulate
from reference_publisher.references import make_reference


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="u_shape")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--horizons", default="10,20,40")
    args = ap.parse_args()
    from lpv_mpc_controller import kernels
    print(f"# step latency, {args.scenario} {args.duration:.0f} s, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, "
          f"kernels: {'numba' if kernels.AVAILABLE else 'numpy'}")
    print("| controller | Np=Nc | steps | step median [ms] | step p99 [ms] | OSQP solve median [ms] | "
          "OSQP update median [ms] | outside OSQP median [us] | step / solve | step / (solve + update) | "
          "per-step step / solve: median, p90 | QPs per step |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    ref = make_reference(args.scenario)
    for name in args.controllers.split(","):
        for h in map(int, args.horizons.split(",")):
            cfg = thesis_preset(args.scenario, name)
            cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, horizon=h, control_horizon=h))
            steps_s, solve_s, upd_s, nqp = [], [], [], []
            from lpv_mpc_controller import core as core_mod
            orig = core_mod.ControllerCore.compute

            def spy(self, *a, **k):
                cmd = orig(self, *a, **k)
                if cmd.result is not None:
                    steps_s.append(cmd.result.step_s)
                    solve_s.append(cmd.result.qp_solve_s)
                    upd_s.append(cmd.result.qp_update_s)
                    nqp.append(cmd.result.n_qp)
                return cmd
            core_mod.ControllerCore.compute = spy
            try:
                r = simulate(ref, cfg, duration=args.duration, compute_metrics=False)
            finally:
                core_mod.ControllerCore.compute = orig
            st, so, up = (np.array(v) * 1e3 for v in (steps_s, solve_s, upd_s))
            note = f" (stopped: {r.aborted.split(':')[0]})" if r.aborted else ""
            print(f"| {name}{note} | {h} | {len(st)} | {np.median(st):.3f} | {np.percentile(st, 99):.3f} | "
                  f"{np.median(so):.3f} | {np.median(up):.3f} | {np.median(st - so - up) * 1e3:.1f} | "
                  f"{np.median(st) / np.median(so):.2f} | "
                  f"{np.median(st) / np.median(so + up):.2f} | {np.median(st / so):.2f}, "
                  f"{np.percentile(st / so, 90):.2f} | {np.mean(nqp):.2f} |", flush=True)


if __name__ == "__main__":
    main()
