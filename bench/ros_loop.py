"""Lock-step closed loop over DDS: the U-shape (140 s simulated) through the three node processes.

    .venv/bin/python bench/ros_loop.py [--scenario u_shape] [--controller lpv] [--repeat 1] [--profile]

Prints the closed loop's wall time (first state published to last state, as the plant measures
it), the whole run's wall time with process start-up and shut-down, and the ratio of simulated
to wall time (target: at least 20x faster than real time). The controller is the thesis setting
(LPV-MPC, Np = Nc = 10, Ts = 0.05 s, the thesis's weights for the scenario). With --profile the
three nodes run under cProfile and the top functions of each are printed: where the time goes.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import pstats
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from av_foundation import params as P  # noqa: E402
from lpv_mpc_av import ros_run  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="u_shape")
    ap.add_argument("--controller", default="lpv")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--profile", action="store_true", help="run the nodes under cProfile and print hot spots")
    ap.add_argument("--out", default=None, help="keep outputs here (default: a temporary directory)")
    args = ap.parse_args(argv)
    dom = args.domain_id if args.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID") or 150 + os.getpid() % 50)
    cfg = P.thesis_preset(args.scenario, args.controller)
    out_root = pathlib.Path(args.out or tempfile.mkdtemp(prefix="ros_loop_"))
    prof_dir = out_root / "profiles"
    if args.profile:
        prof_dir.mkdir(parents=True, exist_ok=True)

        def profiled(module, *a):
            name = module.split(".")[0]
            return [sys.executable, "-m", "cProfile", "-o", str(prof_dir / f"{name}.prof"), "-m", module, *a]
        ros_run.procs.python_module_cmd = profiled
    ratios = []
    for i in range(args.repeat):
        t0 = time.monotonic()
        r = ros_run.run_closed_loop(args.scenario, cfg, "lockstep", args.duration, out_root / f"run{i}",
                                    domain_id=dom, weights=None)
        total = time.monotonic() - t0
        if not r["ok"]:
            print(f"run failed: {r['error']}")
            return 1
        sim_t = r["sim_time_s"]
        loop = r["loop_wall_s"]
        ratios.append(sim_t / loop)
        c = r["controller_summary"]
        print(f"{args.scenario} / {cfg.formulation} lock-step over DDS: {sim_t:.1f} s simulated "
              f"({c['steps'] - 1} steps) in {loop:.2f} s wall -> {sim_t / loop:.1f}x faster than real time "
              f"({1e3 * loop / max(1, c['steps'] - 1):.2f} ms per step); whole run with start-up and "
              f"shut-down {total:.2f} s; cross-track max {r['metrics']['cross_track_max_m']:.4f} m; "
              f"controller solve mean {c['solve_ms_mean']:.3f} ms, max step {c['step_ms_max']:.2f} ms")
    if len(ratios) > 1:
        print(f"ratio over {len(ratios)} runs: min {min(ratios):.1f}x, max {max(ratios):.1f}x")
    print(f"target >= 20x: {'met' if min(ratios) >= 20.0 else 'NOT met'}")
    if args.profile:
        for f in sorted(prof_dir.glob("*.prof")):
            print(f"\n== {f.stem}: top functions by own time")
            pstats.Stats(str(f)).sort_stats("tottime").print_stats(12)
    return 0


if __name__ == "__main__":
    sys.exit(main())
