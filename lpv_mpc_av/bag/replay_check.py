"""``lpv-mpc replay-check DIR``: a regression check for any recorded run.

Replays the bag's ``/vehicle/state`` and ``/reference/path`` (with ``/clock`` from bag time) into a
fresh ``controller`` node in open loop — its command, prediction and diagnostics topics remapped
under ``/replay`` — records what it answers, and compares each replayed command with the recorded
command of the same state stamp. Prints the largest differences of steering angle and
acceleration; exits 0 when every recorded command was answered within ``--tolerance``.

A lock-step bag replays exactly (the controller sees the same states and windows in the same
order, so its warm starts and scheduling follow the recorded run): the difference is 0 unless the
controller code or its parameters changed. ``--offline`` runs the same check without ROS, feeding
:class:`ControllerCore` directly (each state with the last reference window recorded before it).

The controller's parameters come from ``--params-file``, else from the bag (``lpv-mpc run --bag``
stores them in metadata.yaml's custom_data), else config/controller.yaml.
"""
from __future__ import annotations

import pathlib
import sys
import tempfile
import time

import numpy as np
import yaml

from . import topics as T
from .errors import BagError

CUSTOM_PARAMS_KEY = "lpv_mpc_av.controller_params"
CUSTOM_SCENARIO_KEY = "lpv_mpc_av.scenario"
CUSTOM_ABORTED_KEY = "lpv_mpc_av.aborted"


def annotate_bag(bag_dir, *, scenario: str | None = None, controller_params: dict | None = None,
                 aborted: str | None = None) -> None:
    """Store the run's scenario, controller parameters and (if the plant stopped it early) why,
    in metadata.yaml's custom_data."""
    from . import metadata as md
    meta = md.read(bag_dir)
    custom = dict(meta.custom_data or {})
    if scenario is not None:
        custom[CUSTOM_SCENARIO_KEY] = str(scenario)
    if controller_params is not None:
        custom[CUSTOM_PARAMS_KEY] = yaml.safe_dump(controller_params, sort_keys=False)
    if aborted:
        custom[CUSTOM_ABORTED_KEY] = str(aborted)
    meta.custom_data = custom
    md.write(bag_dir, meta)


def bag_controller_params(bag_dir) -> dict | None:
    from . import metadata as md
    try:
        custom = md.read(bag_dir).custom_data or {}
    except BagError:
        return None
    text = custom.get(CUSTOM_PARAMS_KEY)
    return yaml.safe_load(text) if text else None


def bag_custom(bag_dir, key: str) -> str | None:
    from . import metadata as md
    try:
        return (md.read(bag_dir).custom_data or {}).get(key)
    except BagError:
        return None


def bag_scenario(bag_dir) -> str | None:
    return bag_custom(bag_dir, CUSTOM_SCENARIO_KEY)


def controller_params(bag_dir, params_file=None) -> dict:
    from lpv_mpc_av.params import config_path, load_ros_params
    if params_file:
        return dict(load_ros_params(params_file, "controller"))
    return bag_controller_params(bag_dir) or dict(load_ros_params(config_path("controller.yaml"), "controller"))


def recorded_commands(bag_dir) -> dict[int, np.ndarray]:
    """state stamp [ns] -> recorded (delta, a)."""
    from .reader import read_bag
    command, state, reference = T.resolve(T.COMMAND), T.resolve(T.STATE), T.resolve(T.REFERENCE)
    msgs = read_bag(bag_dir, [command], require=(command, state, reference))
    out = {}
    for _, m in msgs[command]:
        names = list(m.name)
        pos = list(m.position)
        try:
            u = np.array([pos[names.index(T.STEERING_NAME)], pos[names.index(T.ACCEL_NAME)]], dtype=float)
        except (ValueError, IndexError):
            continue
        out[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec] = u
    return out


def compare(recorded: dict, replayed: dict, tolerance: float) -> dict:
    common = sorted(set(recorded) & set(replayed))
    missing = sorted(set(recorded) - set(replayed))
    if common:
        d = np.array([np.abs(replayed[k] - recorded[k]) for k in common])
        worst = int(np.argmax(d.max(axis=1)))
        res = {"max_delta_diff": float(d[:, 0].max()), "max_accel_diff": float(d[:, 1].max()),
               "worst_stamp_s": common[worst] / 1e9}
    else:
        res = {"max_delta_diff": float("nan"), "max_accel_diff": float("nan"), "worst_stamp_s": float("nan")}
    res.update(compared=len(common), recorded=len(recorded), missing=len(missing),
               first_missing_s=missing[0] / 1e9 if missing else None, tolerance=tolerance)
    res["ok"] = bool(common) and not missing and max(res["max_delta_diff"], res["max_accel_diff"]) <= tolerance
    return res


# ------------------------------------------------------------------ offline (no ROS)
def replay_offline(bag_dir, params: dict) -> dict[int, np.ndarray]:
    """Feed the bag's states and reference windows to ControllerCore in log-time order."""
    from mcap.reader import make_reader

    from lpv_mpc_av.msg_math import join_ns, quat_to_yaw
    from lpv_mpc_av.params import controller_config_from_params
    from lpv_mpc_controller.core import ControllerCore

    from .reader import read_bag
    from .tools import find_mcap
    cfg = controller_config_from_params({k: v for k, v in params.items()})
    core = ControllerCore(cfg)
    states = read_bag(bag_dir, [T.resolve(T.STATE)])[T.resolve(T.STATE)]
    raw_paths = []
    with open(find_mcap(bag_dir), "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=[T.resolve(T.REFERENCE)], log_time_order=True):
            raw_paths.append((message.log_time, message.data))
    from lpv_mpc_av.ros_conv import decode_path
    paths = [(t, decode_path(raw)) for t, raw in raw_paths]
    cover_ns = (cfg.mpc.horizon + 1) * cfg.mpc.ts_ns

    def covers(w, t_ns):
        return len(w) >= 2 and int(w.t_ns[0]) <= t_ns and int(w.t_ns[-1]) >= t_ns + cover_ns

    out, j, wp = {}, 0, None
    last = None
    for log_ns, m in states:
        while j < len(paths) and paths[j][0] <= log_ns:
            wp = paths[j][1]
            j += 1
        t_ns = join_ns(m.header.stamp.sec, m.header.stamp.nanosec)
        if t_ns == last:
            continue  # a re-sent state gets the same answer
        if wp is None or not covers(wp, t_ns):
            # lock-step: the node waited for the next window that covers its horizon
            later = next((w for _, w in paths[j:] if covers(w, t_ns)), None)
            wp = later if later is not None else wp
        q, p, tw = m.pose.pose.orientation, m.pose.pose.position, m.twist.twist
        x = np.array([tw.linear.x, tw.linear.y, quat_to_yaw(q.x, q.y, q.z, q.w), tw.angular.z, p.x, p.y])
        out[t_ns] = core.compute(t_ns, x, wp).u.copy()
        last = t_ns
    return out


# ------------------------------------------------------------------ through ROS
def replay_ros(bag_dir, params: dict, *, rate: float, timeout_s: float, domain_id: int | None,
               log_dir: pathlib.Path) -> dict[int, np.ndarray]:
    """Player -> fresh controller node -> listener; returns replayed commands by stamp."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from lpv_mpc_av import procs
    from lpv_mpc_av.msg_math import join_ns

    env = procs.ros_env(domain_id)
    params = dict(params)
    params.update(mode="lockstep", use_sim_time=True)
    pfile = log_dir / "replay_controller.yaml"
    pfile.write_text(yaml.safe_dump({"controller": {"ros__parameters": params}}, sort_keys=False))
    n_states = len(recorded_commands(bag_dir))
    got: dict[int, np.ndarray] = {}
    import os
    old = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION")}
    os.environ.update({k: env[k] for k in old})
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("replay_check", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    sub = node.create_subscription(
        JointState, "/replay/" + T.COMMAND,
        lambda m: got.__setitem__(join_ns(m.header.stamp.sec, m.header.stamp.nanosec),
                                  np.array(m.position[:2], dtype=float)),
        QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    started = []
    try:
        ctl = procs.start("controller", procs.python_module_cmd(
            "lpv_mpc_controller.node", "--ros-args", "--params-file", str(pfile),
            "-r", f"{T.COMMAND}:=/replay/{T.COMMAND}", "-r", f"{T.PREDICTED}:=/replay/{T.PREDICTED}",
            "-r", f"{T.DIAGNOSTICS}:=/replay{T.DIAGNOSTICS}"), env=env, log_dir=log_dir, timeout_s=timeout_s)
        started.append(ctl)
        # wait until the controller subscribes to the state topic
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and node.count_publishers("/replay/" + T.COMMAND) == 0:
            executor.spin_once(timeout_sec=0.1)
            if ctl.popen.poll() is not None:
                raise BagError(f"the controller exited with code {ctl.popen.returncode}: see {ctl.log_path}")
        player = procs.start("player", procs.python_module_cmd(
            "lpv_mpc_av.bag.player_node", str(bag_dir), "--topics", T.resolve(T.STATE), T.resolve(T.REFERENCE), "--clock", "200",
            "--rate", str(rate), "--wait-for-subscribers", "10", "--no-progress", "--qos-depth", "5000"),
            env=env, log_dir=log_dir, timeout_s=timeout_s)
        started.append(player)
        while time.monotonic() < ctl.deadline:
            executor.spin_once(timeout_sec=0.05)
            if player.popen.poll() is not None:
                # the last states are still on their way: drain for a moment
                t_drain = time.monotonic() + 3.0
                while time.monotonic() < t_drain and len(got) < n_states:
                    executor.spin_once(timeout_sec=0.05)
                break
    finally:
        procs.stop_all(started)
        node.destroy_subscription(sub)
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return got


def configure_parser(p):
    p.add_argument("bag", help="bag directory recorded from a run")
    p.add_argument("--params-file", default=None, help="controller parameters (default: from the bag, else config/controller.yaml)")
    p.add_argument("--tolerance", type=float, default=1e-9, help="largest accepted command difference")
    p.add_argument("--rate", type=float, default=5.0, help="playback speed factor (default 5)")
    p.add_argument("--offline", action="store_true", help="no ROS: feed ControllerCore directly")
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument("--timeout", type=float, default=900.0, help="wall-clock limit [s]")


def run(args) -> int:
    try:
        params = controller_params(args.bag, args.params_file)
        recorded = recorded_commands(args.bag)
        if args.offline:
            replayed = replay_offline(args.bag, params)
        else:
            with tempfile.TemporaryDirectory(prefix="replay-check-") as tmp:
                replayed = replay_ros(args.bag, params, rate=args.rate, timeout_s=args.timeout,
                                      domain_id=args.domain_id, log_dir=pathlib.Path(tmp))
    except BagError as exc:
        print(f"lpv-mpc replay-check: error: {exc}", file=sys.stderr)
        return 2
    r = compare(recorded, replayed, args.tolerance)
    print(f"replay-check {args.bag} ({'offline' if args.offline else 'through a controller node'}): "
          f"{r['compared']}/{r['recorded']} commands compared, {r['missing']} not answered; largest difference "
          f"steering {r['max_delta_diff']:.3g} rad, acceleration {r['max_accel_diff']:.3g} m/s^2 "
          f"(at t = {r['worst_stamp_s']:.3f} s); {'OK' if r['ok'] else 'DIFFERENT'} at tolerance {r['tolerance']:g}")
    return 0 if r["ok"] else 1
