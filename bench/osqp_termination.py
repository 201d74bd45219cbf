"""How often OSQP should check convergence (not a test: prints figures).

``osqp_check_termination`` trades iterations against termination checks: a warm-started QP that
has converged after 5 iterations still runs to the next check. For each setting, runs `lpv` on
every scenario in the thesis setting and the shipped default and prints the mean and median
controller step, the median OSQP solve and iterations, step / solve, and the summed mean step
over all runs (the controller's total time; lower is better), each cell the fastest of
``--repeat`` interleaved runs. The shipped value is the setting with the lowest total.
Usage: python bench/osqp_termination.py [--values 5,10,25] [--controller lpv] [--repeat 3]
"""
import argparse
import dataclasses

import numpy as np

from av_foundation.params import default_controller_config, thesis_preset
from lpv_mpc_av.sim import simulate
from av_foundation.references import double_lane_change, make_reference

RUNS = [("thesis", "ramp"), ("thesis", "parabola"), ("thesis", "u_shape"),
        ("default", "ramp"), ("default", "parabola"), ("default", "u_shape"), ("default", "lane_change")]


def config(preset, scenario, controller):
    if preset == "thesis":
        return thesis_preset(scenario, controller)
    return dataclasses.replace(default_controller_config(), formulation=controller)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--values", default="5,10,25")
    ap.add_argument("--controller", default="lpv")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved repetitions; the fastest counts")
    args = ap.parse_args()
    values = [int(v) for v in args.values.split(",")]
    best = {}  # (value, run) -> (mean step, run result) of the fastest repetition
    for _ in range(args.repeat):
        for preset, scenario in RUNS:
            ref = double_lane_change() if scenario == "lane_change" else make_reference(scenario)
            for v in values:  # interleaved, so that a noisy moment hits every setting alike
                cfg = config(preset, scenario, args.controller)
                cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, osqp_check_termination=v))
                r = simulate(ref, cfg)
                key = (v, preset, scenario)
                if key not in best or r.step_s.mean() < best[key][0]:
                    best[key] = (r.step_s.mean(), r)
    print(f"# fastest of {args.repeat} interleaved runs per cell")
    print("| check every | preset | scenario | step mean [ms] | step median [ms] | step p99 [ms] | "
          "solve median [ms] | iterations median | step / solve | cross-track max [m] |")
    print("|---:|---|---|---:|---:|---:|---:|---:|---:|---:|")
    totals = {}
    for v in values:
        totals[v] = 0.0
        for preset, scenario in RUNS:
            mean, r = best[(v, preset, scenario)]
            st, so = r.step_s * 1e3, r.qp_solve_s * 1e3
            totals[v] += mean * 1e3
            print(f"| {v} | {preset} | {scenario} | {mean * 1e3:.4f} | {np.median(st):.4f} | "
                  f"{np.percentile(st, 99):.3f} | {np.median(so):.4f} | "
                  f"{np.median(r.qp_iter):.0f} | {np.median(st) / np.median(so):.2f} | "
                  f"{r.metrics['cross_track_max_m']:.4f} |")
    print()
    fastest = min(totals, key=totals.get)
    for v, t in totals.items():
        print(f"check every {v}: summed mean step {t:.3f} ms ({t / totals[fastest] - 1:+.1%} against {fastest})")


if __name__ == "__main__":
    main()
