"""What ``lpv-mpc run`` makes of a finished run (:func:`lpv_mpc_av.ros_run.run_closed_loop`): the
metrics and achieved figures from the plant's trajectory, the bag checked against it and annotated
for ``lpv-mpc replay-check``, the judgement (outcome completed | failed | incomplete | error, with
what was not achieved) and the printed summary.

The real-time plant's faults (:mod:`av_plant_sim.faults`) are part of it: the command watchdog
(``result["watchdog"]``: how often it fired and for how long; reported, the run is judged as
usual) and starvation (``result["starvation"]``: the plant got no CPU for longer than its
``max_gap``; the run's clock paused, so the run is ``incomplete`` with "plant starved for X s
(machine overloaded)", never a vehicle failure).
"""
from __future__ import annotations

import pathlib

from av_foundation.msg_math import NS_PER_S
from av_foundation.ros import topics as T
from lpv_mpc_av import metrics as M

REALTIME_MIN_STEP_FRACTION = 0.9  # realtime: fewer controller steps than this share of duration/ts is reported
REALTIME_START_ACK_S = 0.5  # realtime: vehicle/start acknowledged by the reference later than this is reported


def add_trajectory(result: dict, traj: pathlib.Path, reference, cfg, sim: bool) -> None:
    """Metrics and achieved figures from the plant's trajectory (times relative to its origin)."""
    from av_plant_sim.trajectory import read_trajectory, trajectory_info
    t_ns, states, inputs, aborted = read_trajectory(traj)
    info = trajectory_info(traj)
    result["aborted"] = aborted
    if aborted and result["outcome"] == "failed":
        result["failure"] = aborted
    origin = int(info["origin_ns"]) if info.get("origin_ns", "None") not in ("None", "") else (
        int(t_ns[0]) if len(t_ns) else None)
    result["origin_ns"] = origin
    result["steps"] = max(0, len(t_ns) - 1)
    if "hold_wall_s" in info:
        result["hold_wall_s"] = float(info["hold_wall_s"])
    if "start_acked_s" in info:  # realtime: when the reference had acknowledged vehicle/start
        result["start_acked_s"] = None if info["start_acked_s"] == "None" else float(info["start_acked_s"])
    add_faults(result, info)
    if len(t_ns) > 1:
        t = (t_ns - origin) / NS_PER_S
        qp_fail = result.get("controller_summary", {}).get("qp_failures", 0)
        result["metrics"] = M.evaluate(t, states, inputs, reference, cfg.constraints, cfg.vehicle,
                                       qp_failures=qp_fail)
        result["sim_time_s"] = result["achieved_duration_s"] = float(t[-1])
        if "loop_wall_s" in info:
            result["loop_wall_s"] = float(info["loop_wall_s"])
            if sim:
                result["realtime_factor"] = float(t[-1]) / max(result["loop_wall_s"], 1e-9)
    else:
        result["sim_time_s"] = result["achieved_duration_s"] = 0.0


def add_faults(result: dict, info: dict) -> None:
    """The watchdog's and the starvation's figures of the trajectory's ``# key: value`` lines."""
    if "watchdog_fires" in info:
        result["watchdog"] = {"fires": int(info["watchdog_fires"]), "s": float(info["watchdog_s"])}
    if "starvations" in info:
        result["starvation"] = {"count": int(info["starvations"]), "s": float(info["starved_s"]),
                                "max_s": float(info.get("starved_max_s", 0.0))}


def starvation_text(result: dict) -> str:
    s = result.get("starvation") or {}
    if not s.get("count"):
        return ""
    return (f"plant starved for {s['s']:.2f} s (machine overloaded): {s['count']} gap(s), the longest "
            f"{s['max_s']:.2f} s, not integrated; the run's clock paused")


def faults_text(result: dict) -> str:
    """One line on the real-time plant's faults ('' when there were none)."""
    w = result.get("watchdog") or {}
    parts = [f"command watchdog fired {w['fires']}x for {w['s']:.2f} s in all (no command for longer than "
             "command_timeout: the plant stopped the vehicle)"] if w.get("fires") else []
    if starvation_text(result):
        parts.append(starvation_text(result))
    return "; ".join(parts)


def check_bag(result: dict, bag_dir, traj: pathlib.Path, ns: str) -> None:
    """Does the bag hold every state of the run (the trajectory's stamps)?"""
    if not traj.exists():
        return
    from av_plant_sim.trajectory import read_trajectory
    try:
        from lpv_mpc_av.bag.reader import read_bag
        t_ns, _x, _u, _a = read_trajectory(traj)
        topic = T.resolve(T.STATE, ns)
        stamps = {m.header.stamp.sec * NS_PER_S + m.header.stamp.nanosec
                  for _t, m in read_bag(bag_dir, [topic]).get(topic, [])}
    except Exception as exc:  # noqa: BLE001 - a bag that cannot be read is reported, not fatal here
        result["issues"].append(f"the bag could not be read back: {type(exc).__name__}: {exc}")
        return
    wanted = {int(t) for t in t_ns}
    result["bag_states"] = len(wanted & stamps)
    missing = len(wanted - stamps)
    if missing:
        result["issues"].append(f"the bag holds {len(wanted) - missing} of the run's {len(wanted)} states "
                                f"({missing} missing)")


def judge(result: dict, duration: float, ts: float, sim: bool) -> None:
    """Compare what was achieved with what was asked; set outcome, ok and error."""
    steps_req = int(round(duration / ts)) if sim else None
    result["steps_requested"] = steps_req
    if result["outcome"] in ("completed", "failed"):
        issues = result["issues"]
        if starvation_text(result):
            issues.insert(0, starvation_text(result))
        if result["outcome"] == "completed":
            achieved = result.get("achieved_duration_s", 0.0)
            if achieved < duration - (0.5 * ts if sim else max(2 * ts, 0.05)):
                issues.insert(0, f"ran {achieved:.3f} s of the {duration:g} s asked")
            if sim and result.get("steps") != steps_req:
                issues.append(f"{result.get('steps')} of {steps_req} control periods")
            c = result.get("controller_summary")
            if not sim and c is not None:
                want = duration / ts
                if c.get("steps", 0) < REALTIME_MIN_STEP_FRACTION * want:
                    issues.append(f"the controller answered {c.get('steps', 0)} of the run's {want:.0f} periods")
            elif not sim and c is None:
                issues.append("the controller wrote no summary")
            if not sim and "start_acked_s" in result:
                late = result["start_acked_s"]
                if late is None or late > REALTIME_START_ACK_S:
                    issues.append("the reference learned the run's start " + (
                        "never" if late is None else f"{late:.2f} s late") + ": until then its windows were "
                        "anchored at their own time")
            if issues:
                result["outcome"] = "incomplete"
                result["error"] = "; ".join(issues)
        elif result["outcome"] == "failed":
            result["error"] = f"the run failed: {result.get('failure') or 'the plant exited with code 3'}"
            if issues:
                result["error"] += "; " + "; ".join(issues)
    result["ok"] = result["outcome"] == "completed"


def annotate_run_bag(bag_dir, scenario, params, result, plant: str | None = None) -> None:
    """Store scenario, controller parameters and the plant's label in the bag's metadata (for
    lpv-mpc replay-check and report)."""
    try:
        from lpv_mpc_av.bag.replay_check import annotate_bag
    except ImportError:
        return
    try:
        annotate_bag(bag_dir, scenario=scenario, controller_params=params, aborted=result.get("aborted") or "",
                     plant=plant)
    except Exception as exc:  # noqa: BLE001 - the bag itself is fine; say why it has no annotation
        result["bag_annotation_error"] = f"{type(exc).__name__}: {exc}"


def print_summary(r: dict) -> None:
    status = {"completed": "ok", "failed": "FAILED (the run failed)", "incomplete": "INCOMPLETE",
              "error": "ERROR"}[r.get("outcome", "error")]
    loop = (f"; closed loop {r['loop_wall_s']:.2f} s, {r['realtime_factor']:.1f}x real time"
            if r.get("realtime_factor") else "")
    ns = f" in {r['namespace']}" if r.get("namespace", "/") != "/" else ""
    print(f"lpv-mpc run: {r['scenario']} / {r['controller']} / {r['mode']}{ns}: {status} "
          f"({r.get('sim_time_s', 0.0):.2f} s of {r['duration_s']:g} s asked, {r.get('steps', 0)} steps"
          + (f" of {r['steps_requested']}" if r.get("steps_requested") is not None else "")
          + f"; {r['wall_s']:.2f} s wall with start-up{loop})")
    if r.get("start_delay_s") is not None:
        print(f"  shared start {r['start_delay_s']:.2f} s after launch (t0 = "
              f"{(r.get('origin_ns') or 0) / NS_PER_S:.3f} s; nothing of the scenario is lost to the start-up)")
    if r.get("error"):
        print(f"error: {r['error']}" if r.get("outcome") != "failed" else f"  {r['error']}")
    if faults_text(r):
        print(f"  faults: {faults_text(r)}")
    m = r.get("metrics")
    if m:
        print(f"  cross-track max {m['cross_track_max_m']:.4f} m, rms {m['cross_track_rms_m']:.4f} m; "
              f"position max {m['position_max_m']:.4f} m; fitness {m['fitness']:.3f}")
    c = r.get("controller_summary")
    if c:
        print(f"  controller: {c['steps']} steps ({c['warn']} warn, {c['error']} error, {c['safe']} safe), "
              f"{c['qp_failures']} QP failures, {c['deadline_misses']} deadline misses, max step "
              f"{c['step_ms_max']:.2f} ms, max latency {c['latency_max_ms']:.2f} ms")
    if r.get("aborted") and r.get("outcome") != "failed":
        print(f"  aborted: {r['aborted']}")
    print(f"  outputs: {r['out_dir']} (summary.json, trajectory.csv, controller.json, params/)")
    print(f"  logs:    {', '.join(f'{k}: {v}' for k, v in r['logs'].items())}")
    if r.get("bag_dir"):
        print(f"  bag:     {r['bag_dir']}")
