"""ROS-free closed-loop speed (not a test): the U-shape (140 s) with lpv, as a multiple of real time.
Target: at least 100x faster than real time. Also prints the split between controller and plant.
A 1 s run of each configuration first loads (or compiles) the kernels, outside the timing.
``--measurements`` also writes the table into docs/measurements.md (block closed_loop)."""
import argparse
import sys
import time

import numpy as np

from av_foundation.params import default_controller_config, thesis_preset
from lpv_mpc_av.sim import simulate
from av_foundation.references import make_reference
from lpv_mpc_av.tools.doc_blocks import bench_command, recorded


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--measurements", action="store_true", help="also write the table into docs/measurements.md")
    args = ap.parse_args()
    with recorded("closed_loop", bench_command("bench/closed_loop.py", sys.argv[1:]), args.measurements):
        report()


def report():
    ref = make_reference("u_shape")
    for cfg in (thesis_preset("u_shape", "lpv"), default_controller_config()):
        simulate(ref, cfg, duration=1.0, compute_metrics=False)  # compile or load the kernels: not timed
    print("| configuration | sim time [s] | wall time [s] | x real time | controller share | plant+loop share |")
    print("|---|---:|---:|---:|---:|---:|")
    for label, cfg in (("thesis preset (Np=Nc=10)", thesis_preset("u_shape", "lpv")),
                       ("shipped default (Np=30, Nc=15)", default_controller_config())):
        t0 = time.perf_counter()
        r = simulate(ref, cfg, compute_metrics=False)
        wall = time.perf_counter() - t0
        ctrl = float(np.sum(r.step_s))
        print(f"| {label} | {r.t[-1]:.1f} | {wall:.2f} | {r.t[-1] / wall:.0f} | {ctrl / wall:.0%} | "
              f"{1 - ctrl / wall:.0%} |", flush=True)


if __name__ == "__main__":
    main()
