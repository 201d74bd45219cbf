"""Step time on hard inputs (not a test: prints figures).

Cases, with the shipped default controller (lpv, Np = 30, Nc = 15, Ts = 0.05 s) in real-time
mode (the per-step time budget, ``time_budget`` x Ts, enforced inside OSQP):
- ``figure8``: a timed figure-eight (written as a t,X,Y CSV and loaded like a user path) whose
  speed profile needs 3.2 m/s^2 of longitudinal acceleration, more than accel_max = 1 m/s^2;
- ``far_off``: the U-shape started 20 m to the side of its start with a 30 deg heading error;
- ``lane_change``: the double lane change;
- ``u_shape``: the U-shape itself (its p99 / median ratio is the conditioning figure).
For each: step median, p99, max [ms], OSQP iterations p99 / max, the steps per status class
(solved, inaccurate, budget = time budget or iteration cap ran out, fallback) and cross-track
max. ``--max-iter`` / ``--budget`` / ``--offline`` reproduce other settings (e.g. the old cap:
``--max-iter 4000 --offline``).
``--measurements`` also writes the table into docs/measurements.md (block adversarial).
Usage: python bench/adversarial.py [--cases figure8,far_off,lane_change,u_shape] [--repeat 1] [--measurements]
"""
import argparse
import dataclasses
import math
import os
import pathlib
import platform
import sys
import tempfile
import time

import numpy as np

from av_foundation.params import default_controller_config
from lpv_mpc_av.sim import simulate
from av_foundation.references import make_reference
from lpv_mpc_av.tools.doc_blocks import bench_command, recorded

FIG8_ACCEL = 3.2  # [m/s^2] peak |dv/dt| of the figure-eight's speed profile


def figure_eight_csv(path: pathlib.Path, a: float = 60.0, accel: float = FIG8_ACCEL, laps: float = 1.5) -> float:
    """X = a sin(w t), Y = (a / 2) sin(2 w t), with w chosen so that the peak tangential
    acceleration of this timing is ``accel``; written as t,X,Y at 0.1 s. Returns w."""
    def peak_accel(w):
        t = np.linspace(0.0, 2 * math.pi / w, 4001)
        v = np.hypot(a * w * np.cos(w * t), a * w * np.cos(2 * w * t))
        return float(np.max(np.abs(np.gradient(v, t))))
    lo, hi = 1e-3, 2.0
    for _ in range(60):  # peak_accel grows as w^2
        w = 0.5 * (lo + hi)
        lo, hi = (w, hi) if peak_accel(w) < accel else (lo, w)
    w = 0.5 * (lo + hi)
    t = np.arange(0.0, laps * 2 * math.pi / w, 0.1)
    x, y = a * np.sin(w * t), 0.5 * a * np.sin(2 * w * t)
    path.write_text("t,X,Y\n" + "\n".join(f"{float(ti)!r},{float(xi)!r},{float(yi)!r}" for ti, xi, yi in zip(t, x, y)) + "\n")
    return w


def cases(tmp: pathlib.Path):
    fig8 = tmp / "figure8.csv"
    figure_eight_csv(fig8)
    u = make_reference("u_shape")
    far = u.initial_state()
    far[5] += 20.0                 # 20 m to the side
    far[2] += math.radians(30.0)   # 30 deg heading error
    return {
        "figure8": (make_reference(str(fig8)), None, None),
        "far_off": (u, far, 30.0),
        "lane_change": (make_reference("lane_change"), None, None),
        "u_shape": (u, None, None),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="figure8,far_off,lane_change,u_shape")
    ap.add_argument("--max-iter", type=int, default=None, help="OSQP iteration cap (default: the shipped one)")
    ap.add_argument("--budget", type=float, default=None, help="time budget, fraction of Ts (default: shipped)")
    ap.add_argument("--offline", action="store_true", help="no wall-clock budget (as offline runs and PSO)")
    ap.add_argument("--formulation", default="lpv")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--measurements", action="store_true", help="also write the table into docs/measurements.md")
    args = ap.parse_args()
    with recorded("adversarial", bench_command("bench/adversarial.py", sys.argv[1:]), args.measurements):
        report(args)


def report(args):
    cfg = default_controller_config().replace(formulation=args.formulation)
    kw = {}
    if args.max_iter is not None:
        kw["max_iter"] = args.max_iter
    if args.budget is not None:
        kw["time_budget"] = args.budget
    if kw:
        cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, **kw))
    s = cfg.mpc
    budget_ms = s.time_budget * s.ts * 1e3
    print(f"# adversarial inputs, {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"{cfg.formulation} Np={s.horizon} Nc={s.control_horizon} Ts={s.ts}, max_iter={s.max_iter}, "
          f"{'no time budget (offline)' if args.offline else f'time budget {budget_ms:.1f} ms'}")
    print("| case | steps | step median [ms] | step p99 [ms] | step max [ms] | p99 / median | CPU median / p99 / max [ms] | "
          "OSQP iterations p99 / max | solved | inaccurate | budget | fallback | cross-track max [m] |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    from lpv_mpc_controller import core as core_mod
    orig = core_mod.ControllerCore.compute
    cpu = []

    def timed(self, *a, **k):  # the step's CPU time (thread), which a busy machine does not inflate
        c0 = time.thread_time()
        cmd = orig(self, *a, **k)
        cpu.append(time.thread_time() - c0)
        return cmd
    core_mod.ControllerCore.compute = timed
    with tempfile.TemporaryDirectory() as d:
        for name, (ref, x0, duration) in cases(pathlib.Path(d)).items():
            if name not in args.cases.split(","):
                continue
            for _ in range(args.repeat):
                cpu.clear()
                r = simulate(ref, cfg, duration=duration, x0=x0, realtime=not args.offline)
                ms = r.step_s * 1e3
                cms = np.array(cpu[:len(ms)]) * 1e3
                c = r.class_counts()
                med, p99 = np.median(ms), np.percentile(ms, 99)
                note = f" (stopped: {r.aborted.split(':')[0]})" if r.aborted else ""
                print(f"| {name}{note} | {len(ms)} | {med:.3f} | {p99:.3f} | {ms.max():.3f} | {p99 / med:.1f} | "
                      f"{np.median(cms):.2f} / {np.percentile(cms, 99):.2f} / {cms.max():.2f} | "
                      f"{np.percentile(r.qp_iter, 99):.0f} / {r.qp_iter.max()} | {c['qp_solved']} | "
                      f"{c['qp_inaccurate']} | {c['qp_budget']} | {c['qp_fallback']} | "
                      f"{r.metrics.get('cross_track_max_m', float('nan')):.3f} |", flush=True)


if __name__ == "__main__":
    main()
