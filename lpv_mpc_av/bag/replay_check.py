"""``lpv-mpc replay-check DIR``: a regression check for any recorded run.

Replays the bag's ``vehicle/state`` and ``reference/path`` (with ``/clock`` = each state's stamp)
into a fresh ``controller`` node in open loop, in lock-step — each state is sent only after the
command for the previous one came back, with the reference window the recorded controller used —
(its command, prediction and diagnostics topics remapped under ``/replay``), and compares each
replayed command with the recorded command of the same state stamp. Prints the largest differences of steering angle and
acceleration; exits 0 when every recorded command was answered within ``--tolerance``.

A lock-step bag replays exactly (the controller sees the same states and windows in the same
order, so its warm starts and scheduling follow the recorded run): the difference is 0 unless the
controller code or its parameters changed. ``--offline`` runs the same check without ROS, feeding
:class:`ControllerCore` directly, with the same windows. Each state gets the latest window
recorded before it or, when that one does not cover its horizon by the lock-step node's own rule
(:func:`lpv_mpc_controller.horizon.covers`, actuation delay included), the next one that does.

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

from av_foundation.ros import topics as T
from .errors import BagCorruptError, BagError

CUSTOM_PARAMS_KEY = "lpv_mpc_av.controller_params"
CUSTOM_SCENARIO_KEY = "lpv_mpc_av.scenario"
CUSTOM_ABORTED_KEY = "lpv_mpc_av.aborted"
CUSTOM_PLANT_KEY = "lpv_mpc_av.plant"  # the simulated vehicle's label (PlantConfig.label()), for lpv-mpc report


def annotate_bag(bag_dir, *, scenario: str | None = None, controller_params: dict | None = None,
                 aborted: str | None = None, mode: str | None = None, plant: str | None = None) -> None:
    """Store the run's scenario, controller parameters, plant and (if the plant stopped it early) why,
    in the bag's custom_data: metadata.yaml and the MCAP's closing rosbag2 record (so that
    ``bag repair`` and rosbag2 readers of the MCAP alone keep them)."""
    from .tools import update_custom_data
    custom = {}
    if scenario is not None:
        custom[CUSTOM_SCENARIO_KEY] = str(scenario)
    if controller_params is not None:
        custom[CUSTOM_PARAMS_KEY] = yaml.safe_dump(controller_params, sort_keys=False)
    if aborted:
        custom[CUSTOM_ABORTED_KEY] = str(aborted)
    if plant:
        custom[CUSTOM_PLANT_KEY] = str(plant)
    if mode:  # lockstep | realtime: which topic contract the bag is checked against
        from .contract import MODE_KEY
        custom[MODE_KEY] = str(mode)
    update_custom_data(bag_dir, custom)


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
    from av_foundation.params import config_path, load_ros_params
    if params_file:
        return dict(load_ros_params(params_file, "controller"))
    return bag_controller_params(bag_dir) or dict(load_ros_params(config_path("controller.yaml"), "controller"))


def bag_origin_ns(bag_dir) -> int:
    """The run's time origin (vehicle/start, else the first state stamp), for reporting."""
    from .reader import START, read_bag, run_origin
    try:
        return run_origin(read_bag(bag_dir, [START, T.STATE])) or 0
    except BagError:
        return 0


def recorded_commands(bag_dir) -> dict[int, np.ndarray]:
    """state stamp [ns] -> recorded (delta, a)."""
    from .reader import read_bag
    msgs = read_bag(bag_dir, [T.COMMAND], require=(T.COMMAND, T.STATE, T.REFERENCE))
    out = {}
    for _, m in msgs[T.COMMAND]:
        names = list(m.name)
        pos = list(m.position)
        try:
            u = np.array([pos[names.index(T.STEERING_NAME)], pos[names.index(T.ACCEL_NAME)]], dtype=float)
        except (ValueError, IndexError):
            continue
        out[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec] = u
    return out


def compare(recorded: dict, replayed: dict, tolerance: float, origin_ns: int = 0) -> dict:
    """Replayed vs recorded commands; times in the result are relative to ``origin_ns``."""
    common = sorted(set(recorded) & set(replayed))
    missing = sorted(set(recorded) - set(replayed))
    if common:
        d = np.array([np.abs(replayed[k] - recorded[k]) for k in common])
        worst = int(np.argmax(d.max(axis=1)))
        res = {"max_delta_diff": float(d[:, 0].max()), "max_accel_diff": float(d[:, 1].max()),
               "worst_stamp_s": (common[worst] - origin_ns) / 1e9}
    else:
        res = {"max_delta_diff": float("nan"), "max_accel_diff": float("nan"), "worst_stamp_s": float("nan")}
    res.update(compared=len(common), recorded=len(recorded), missing=len(missing),
               first_missing_s=(missing[0] - origin_ns) / 1e9 if missing else None, tolerance=tolerance)
    res["ok"] = bool(common) and not missing and max(res["max_delta_diff"], res["max_accel_diff"]) <= tolerance
    return res


# ------------------------------------------------------------------ the replay schedule
def _abs(name: str) -> str:
    return "/" + name.lstrip("/")


def replay_schedule(bag_dir, params: dict):
    """What the recorded controller saw, state by state: ``[(state_stamp_ns, state_msg,
    state_cdr, window, window_cdr)]`` in log-time order, each unique state stamp once, with the
    reference window it used: the latest one recorded before the state, or, when that does not
    cover the horizon, the next one that does (a lock-step controller waits for it)."""
    import struct

    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    from av_foundation.params import controller_config_from_params
    from av_foundation.ros.conv import decode_path, stamp_ns

    from .contract import bag_topic
    from .reader import read_bag
    from .tools import find_mcap
    cfg = controller_config_from_params({k: v for k, v in params.items()})
    states = read_bag(bag_dir, [T.STATE])[T.STATE]
    raw_states, raw_paths = [], []
    try:
        with open(find_mcap(bag_dir), "rb") as f:
            reader = make_reader(f)
            names = [c.topic for c in reader.get_summary().channels.values()]
            st_topic, ref_topic = bag_topic(names, T.STATE), bag_topic(names, T.REFERENCE)
            for _schema, channel, message in reader.iter_messages(topics=[st_topic, ref_topic],
                                                                   log_time_order=True):
                (raw_states if channel.topic == st_topic else raw_paths).append(
                    (message.log_time, bytes(message.data)))
    except (McapError, ValueError, EOFError, AttributeError, struct.error) as exc:
        raise BagCorruptError(f"bag {bag_dir}: cannot be read ({exc or type(exc).__name__}); "
                              "run `lpv-mpc bag validate`") from None
    try:
        paths = [(t, decode_path(raw), raw) for t, raw in raw_paths]
    except ValueError as exc:  # ConversionError: a recorded path that is not a usable window
        raise BagCorruptError(f"bag {bag_dir}: a recorded {T.REFERENCE} message is not a reference "
                              f"window ({exc})") from None
    if len(raw_states) != len(states):
        raise BagCorruptError(f"bag {bag_dir}: {len(states)} states decoded but {len(raw_states)} "
                              "read raw; run `lpv-mpc bag validate`")
    return choose_windows([(log_ns, stamp_ns(m.header.stamp), m, raw) for (log_ns, m), (_t, raw)
                           in zip(states, raw_states)], paths, cfg.mpc)


def choose_windows(states, paths, settings):
    """The replay schedule of :func:`replay_schedule` from ``states`` = [(log_ns, stamp_ns, msg,
    cdr)] and ``paths`` = [(log_ns, Waypoints, cdr)], both in log-time order; ``settings``: the
    controller's MPCSettings. A window is used when it covers the state's horizon by the rule
    the lock-step node waits on (:func:`lpv_mpc_controller.horizon.covers`)."""
    from lpv_mpc_controller.horizon import covers
    out, j, cur, last = [], 0, None, None
    for log_ns, t_ns, m, raw_state in states:
        while j < len(paths) and paths[j][0] <= log_ns:
            cur = paths[j]
            j += 1
        if t_ns == last:
            continue  # a re-sent state gets the same answer
        use = cur
        if use is None or not covers(use[1], t_ns, settings):
            later = next((p for p in paths[j:] if covers(p[1], t_ns, settings)), None)
            use = later if later is not None else use
        out.append((t_ns, m, raw_state, None if use is None else use[1],
                    None if use is None else use[2]))
        last = t_ns
    return out


# ------------------------------------------------------------------ offline (no ROS)
def replay_offline(bag_dir, params: dict) -> dict[int, np.ndarray]:
    """Feed the bag's states and reference windows to ControllerCore in log-time order."""
    from av_foundation.params import controller_config_from_params
    from av_foundation.ros.conv import state_from_msg
    from lpv_mpc_controller.core import ControllerCore
    cfg = controller_config_from_params({k: v for k, v in params.items()})
    core = ControllerCore(cfg)
    out = {}
    for t_ns, m, _raw, window, _wraw in replay_schedule(bag_dir, params):
        out[t_ns] = core.compute(t_ns, state_from_msg(m)[1], window).u.copy()
    return out


# ------------------------------------------------------------------ through ROS
def replay_ros(bag_dir, params: dict, *, timeout_s: float, domain_id: int | None,
               log_dir: pathlib.Path, step_timeout_s: float = 30.0, rate=None) -> dict[int, np.ndarray]:
    """Lock-step replay into a fresh controller node: for each recorded state, publish the
    reference window it was answered with (when it changes; acknowledged), /clock = its stamp,
    the state (recorded bytes), then wait for the command answering that stamp before the next.
    Nothing is paced by wall time, so machine load cannot change the result. Returns the
    replayed commands by state stamp (a state not answered within ``step_timeout_s`` is missing).
    ``rate`` is accepted for compatibility and ignored."""
    import os

    import rclpy
    from nav_msgs.msg import Odometry, Path
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from lpv_mpc_av import procs
    from av_foundation.msg_math import join_ns, split_ns

    schedule = replay_schedule(bag_dir, params)
    env = procs.ros_env(domain_id)
    params = dict(params)
    params.update(mode="lockstep", use_sim_time=True)
    # the player sends states faster than a plant would: every one must arrive (the controller's
    # default state QoS is best effort), through ROS's QoS override parameters
    params["qos_overrides"] = {"/" + T.STATE.lstrip("/"): {"subscription": {"reliability": "reliable", "depth": 5000}},
                               "/" + T.REFERENCE.lstrip("/"): {"subscription": {"depth": 100}}}
    pfile = log_dir / "replay_controller.yaml"
    pfile.write_text(yaml.safe_dump({"controller": {"ros__parameters": params}}, sort_keys=False))
    got: dict[int, np.ndarray] = {}
    old = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", *procs.profile_variables(env), "RMW_IMPLEMENTATION")}
    os.environ.update({k: env[k] for k in old})
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("replay_check", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    from av_foundation.ros import qos as Q
    reliable = Q.profile(T.Qos(depth=100))  # the replayed run is sent at once: keep all of it
    latched = Q.offered(T.REFERENCE)
    cmd_topic = "/replay" + _abs(T.COMMAND)
    sub = node.create_subscription(
        JointState, cmd_topic,
        lambda m: got.__setitem__(join_ns(m.header.stamp.sec, m.header.stamp.nanosec),
                                  np.array(m.position[:2], dtype=float)), reliable)
    state_pub = node.create_publisher(Odometry, _abs(T.STATE), reliable)
    path_pub = node.create_publisher(Path, _abs(T.REFERENCE), latched)
    clock_pub = node.create_publisher(Clock, _abs(T.CLOCK), reliable)
    started = []
    t_end = time.monotonic() + timeout_s

    def spin_until(cond, seconds, proc=None):
        limit = min(t_end, time.monotonic() + seconds)
        while not cond():
            if time.monotonic() > limit:
                return False
            executor.spin_once(timeout_sec=0.01)
            if proc is not None and proc.popen.poll() is not None:
                raise BagError(f"the controller exited with code {proc.popen.returncode}: see {proc.log_path}")
        return True

    try:
        ctl = procs.start("controller", procs.python_module_cmd(
            "lpv_mpc_controller.node", "--ros-args", "--params-file", str(pfile),
            "-r", f"{_abs(T.COMMAND)}:={cmd_topic}", "-r", f"{_abs(T.PREDICTED)}:=/replay{_abs(T.PREDICTED)}",
            "-r", f"{_abs(T.DIAGNOSTICS)}:=/replay{_abs(T.DIAGNOSTICS)}"), env=env, log_dir=log_dir,
            timeout_s=timeout_s)
        started.append(ctl)
        # the controller is up when it subscribes the state and the path and its command reaches us
        if not spin_until(lambda: state_pub.get_subscription_count() > 0 and
                          path_pub.get_subscription_count() > 0 and sub.get_publisher_count() > 0,
                          60.0, ctl):
            raise BagError(f"the controller did not come up within 60 s: see {ctl.log_path}")
        clock = Clock()
        window = None
        for t_ns, _m, raw_state, _w, wraw in schedule:
            if wraw is not None and wraw is not window:
                path_pub.publish(wraw)
                path_pub.wait_for_all_acked(Duration(seconds=5))
                window = wraw
            clock.clock.sec, clock.clock.nanosec = split_ns(t_ns)
            clock_pub.publish(clock)
            state_pub.publish(raw_state)
            spin_until(lambda: t_ns in got, step_timeout_s, ctl)
            if time.monotonic() > t_end:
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
    p.add_argument("--rate", type=float, default=None,
                   help="ignored (kept for old scripts): the replay is lock-step, each state waits "
                        "for its command, so machine load cannot change the result")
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
                replayed = replay_ros(args.bag, params, timeout_s=args.timeout,
                                      domain_id=args.domain_id, log_dir=pathlib.Path(tmp))
    except BagError as exc:
        print(f"lpv-mpc replay-check: error: {exc}", file=sys.stderr)
        return 2
    r = compare(recorded, replayed, args.tolerance, bag_origin_ns(args.bag))
    print(f"replay-check {args.bag} ({'offline' if args.offline else 'through a controller node'}): "
          f"{r['compared']}/{r['recorded']} commands compared, {r['missing']} not answered; largest difference "
          f"steering {r['max_delta_diff']:.3g} rad, acceleration {r['max_accel_diff']:.3g} m/s^2 "
          f"(at t = {r['worst_stamp_s']:.3f} s); {'OK' if r['ok'] else 'DIFFERENT'} at tolerance {r['tolerance']:g}")
    return 0 if r["ok"] else 1
