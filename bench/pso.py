"""PSO tuning throughput (not a test): closed-loop evaluations per second with 1 and 2 workers,
parallel efficiency, and the projected time of the thesis setting (50 x 30 = 1,500 evaluations).

Targets (2 cores): ramp (50 s) full setting <= 5 min, U-shape (140 s) <= 12 min, efficiency >= 85%.
Usage: python bench/pso.py [--evals 40] [--scenarios ramp,parabola,u_shape]
"""
import argparse
import os
import time

import numpy as np

from lpv_mpc_av.parallel import ProcessPoolEvaluator, SerialEvaluator
from av_foundation.params import THESIS_WEIGHTS, thesis_preset
from lpv_mpc_av.tune import LOWER, UPPER, ClosedLoopFitness


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--evals", type=int, default=40, help="evaluations per measurement (a PSO-like sample)")
    ap.add_argument("--scenarios", default="ramp,parabola,u_shape")
    ap.add_argument("--controller", default="lpv")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"# PSO evaluation throughput, {os.cpu_count()} cores, {args.evals} evaluations per cell: random "
          f"weights in the thesis bounds, half of them near the thesis weights (as a converging swarm)")
    print("| scenario | evals/s, 1 worker | evals/s, 2 workers | parallel efficiency | "
          "projected 1,500 evals, 2 workers [min] |")
    print("|---|---:|---:|---:|---:|")
    for sc in args.scenarios.split(","):
        obj = ClosedLoopFitness(sc, thesis_preset(sc, args.controller))
        X = rng.uniform(LOWER, UPPER, size=(args.evals, 8))
        X[::2] = np.clip(THESIS_WEIGHTS[sc].vector() * rng.uniform(0.7, 1.3, size=(len(X[::2]), 8)), LOWER, UPPER)
        rates = []
        for ev in (SerialEvaluator(), ProcessPoolEvaluator(2, chunks_per_worker=5)):
            with ev:
                if isinstance(ev, ProcessPoolEvaluator):
                    ev(obj, X[:2])  # start the pool outside the timing
                t0 = time.perf_counter()
                ev(obj, X)
                rates.append(len(X) / (time.perf_counter() - t0))
        eff = rates[1] / (2 * rates[0])
        print(f"| {sc} | {rates[0]:.2f} | {rates[1]:.2f} | {eff:.0%} | {1500 / rates[1] / 60:.1f} |", flush=True)


if __name__ == "__main__":
    main()
