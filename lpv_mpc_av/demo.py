"""``lpv-mpc demo`` (``make demo``): the main job.

Runs the U-shape through the three ROS 2 nodes in lock-step twice, with the LPV-MPC (``lpv``) and
with the thesis's linear MPC (``lti``), thesis weights and horizon, recording each run to an MCAP
bag; then writes the offline report of both bags: the metrics table and the thesis's Figure 5.15
(both paths against the reference) with the rest of the chapter-5 figures. The output directory
is the demo's own: running it again replaces the previous runs and report (a non-empty directory
the demo did not write is refused). A run that fails (the linear MPC diverges on the U-shape by
design: the plant ends it with exit 3) is reported as such and the demo still succeeds; a node
error or a run short of what was asked makes the demo fail.
"""
from __future__ import annotations

import pathlib
import shutil
import sys
import time

RUNS = (("lpv", "LPV-MPC"), ("lti", "Linear MPC"))
MARKER = ".lpv-mpc-demo"  # marks a directory the demo owns: a re-run replaces its runs and report


def configure_parser(p):
    p.add_argument("--out", default="out/demo", help="output directory")
    p.add_argument("--scenario", default="u_shape")
    p.add_argument("--duration", type=float, default=None, help="simulated time (default: the scenario's)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS domain (default: ROS_DOMAIN_ID or 42)")


def run(args) -> int:
    from lpv_mpc_av import report
    from av_foundation.params import thesis_preset
    from lpv_mpc_av.ros_run import RunError, run_closed_loop
    out = pathlib.Path(args.out)
    marker = out / MARKER
    own = {c for c, _ in RUNS} | {"report", MARKER}
    if out.is_dir() and not marker.exists() and not {p.name for p in out.iterdir()} <= own:
        print(f"lpv-mpc demo: error: {out} exists, is not empty and was not written by lpv-mpc demo; "
              f"nothing was changed: choose another --out", file=sys.stderr)
        return 1
    for sub in [c for c, _ in RUNS] + ["report"]:  # the previous demo's results (the demo's own files)
        shutil.rmtree(out / sub, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    marker.write_text("written by lpv-mpc demo; running the demo again replaces lpv/, lti/ and report/ here\n")
    bags = []
    outcomes = []
    t0 = time.perf_counter()
    for controller, label in RUNS:
        run_dir = out / controller
        bag = run_dir / "bag"
        print(f"[demo] {args.scenario} with {label} ({controller}) through plant, reference and controller nodes "
              f"in lock-step, recording {bag}", flush=True)
        try:
            summary = run_closed_loop(args.scenario, thesis_preset(args.scenario, controller), mode="lockstep",
                                      duration=args.duration, out_dir=run_dir, bag_dir=bag,
                                      domain_id=args.domain_id, weights=None)
        except RunError as exc:
            print(f"lpv-mpc demo: error: {exc}", file=sys.stderr)
            return 1
        outcome = summary.get("outcome")
        if outcome not in ("completed", "failed"):
            # a node error or a run short of what was asked: the comparison would be wrong
            print(f"lpv-mpc demo: the {label} run did not complete ({outcome}): {summary.get('error')}",
                  file=sys.stderr)
            return 1
        # a failed run (the vehicle diverged or left the model's domain) is a result, not an error:
        # the thesis's linear MPC loses the U-shape after the turn, and the report shows it
        note = f"; the run FAILED: {summary.get('failure') or summary.get('aborted')}" if outcome == "failed" else ""
        print(f"[demo]   {summary.get('sim_time_s', 0):.1f} s simulated in {summary['wall_s']:.1f} s{note}", flush=True)
        bags.append(bag)
        outcomes.append(f"{label}: " + ("completed" if outcome == "completed" else
                                        f"failed ({summary.get('failure') or summary.get('aborted')})"))
    try:
        runs, reference = report.analyse(bags, scenario=args.scenario, labels=[label for _, label in RUNS])
        md = report.write_report(runs, reference, out / "report")
    except report.ReportError as exc:
        print(f"lpv-mpc demo: error: {exc}", file=sys.stderr)
        return 1
    from lpv_mpc_av.compare import table
    print()
    print(table([(r["label"], r["metrics"]) for r in runs]))
    print(f"\n[demo] runs: {'; '.join(outcomes)}")
    print(f"[demo] done in {time.perf_counter() - t0:.0f} s: report {md}, figure {md.parent / 'path.png'}, "
          f"bags {', '.join(map(str, bags))}")
    return 0
