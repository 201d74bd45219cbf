"""The ``plant`` node: the simulated vehicle (:func:`av_plant_sim.plants.make_plant`) on ROS 2.

``plant_model`` (linear, pacejka, cr-st, cr-std, cr-mb) and ``plant_params`` (a YAML file, a
CommonRoad set or a Pacejka surface) choose the plant, as ``--plant`` / ``--plant-params`` do for
``lpv-mpc sim``; the state published is our state at the centre of gravity (docs/plants.md).

Publishes ``vehicle/state`` (nav_msgs/Odometry), ``vehicle/start`` (std_msgs/Header, latched:
the run's time origin) and, in lock-step, ``/clock``; subscribes ``control/command``
(sensor_msgs/JointState, or the ``command_type``'s message: docs/commands.md). Topic names are relative: ``--ros-args -r __ns:=/car1`` moves them.

**Shared start.** The plant holds the vehicle at its initial state and publishes it until the
first command arrives; only then it fixes the run's time origin t0, publishes ``vehicle/start``
(stamp = t0) and integrates. ``duration`` counts from t0, so a slow start-up (numba compiling,
DDS discovery) loses no step of the scenario. While it waits it says so in its log.

Two modes (parameter ``mode``):

- ``realtime`` (default): the node clock. Before the first command the held initial state is
  published at ``publish_rate``, stamped with the current time, once ``vehicle/start`` has had
  ``min_subscribers`` vehicle/state subscribers (the controller; and the recorder: ``lpv-mpc run
  --bag`` sets 2) and ``start_subscribers`` subscribers (the reference node) for ``start_settle`` seconds (DDS
  discovery is not symmetric: so the reference hears t0 at once, and no controller answers a held
  vehicle for long); t0 is the first command's arrival. Then it integrates at ``integration_rate`` with the latest command held, publishes at
  ``publish_rate`` and ends after ``duration`` seconds.
- ``lockstep``: the plant owns simulated time (``/clock``). t0 is ``start_time_ns`` (default: the
  wall clock at the plant's start, rounded to a whole second). It publishes /clock and the state
  for t_k = t0 + k ts, waits for the command stamped t_k, integrates one control period ``ts``
  and publishes t_k+1. It starts sending once the controller is there (``min_subscribers``
  vehicle/state subscribers and a control/command publisher), re-sends the current state if no
  command came within ``resend_period`` wall seconds, and ends after ``duration`` (default: the
  scenario's). The trajectory relative to t0 equals :func:`lpv_mpc_av.sim.simulate` of the same
  scenario and controller.

Exit status: 0 when the scenario ran its duration; 3 (``EXIT_RUN_FAILED``) when the run failed:
the vehicle went more than ``abort_error_m`` from the reference or left the model's domain (the
log line says which and when); 2 for a bad configuration.

``trajectory_csv`` (optional) receives t_ns, the six states and the applied input, as exact
decimal floats, ``# key: value`` lines (origin_ns, loop_wall_s, hold_wall_s, ...) and an
``# aborted: ...`` line when the run stopped early.
"""
from __future__ import annotations

import math
import pathlib
import sys
import time

from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import qos_policy_name_from_kind
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header

from av_plant_sim.plants import make_plant
from av_plant_sim.vehicle import DEFAULT_SUBSTEPS, PlantDomainError
from av_foundation.ros.commands import command_reader, command_type_spec
from av_foundation import params as P
from av_foundation.ros import conv as C
from av_foundation.ros import qos as Q
from av_foundation.ros import topics as T
from av_foundation.ros.topics import START
from av_foundation.msg_math import NS_PER_S
from av_foundation.ros.params import (EXIT_OK, EXIT_RUN_FAILED, ConfigError, Spec, declare, node_main,
                                   vehicle_specs)
from av_foundation.references import ReferenceError, make_reference

NODE_NAME = "plant"
MODES = ("realtime", "lockstep")
DEFAULT_MODE = "realtime"
DEFAULT_SCENARIO = "u_shape"
CSV_HEADER = "t_ns,Vx,Vy,psi,psidot,X,Y,delta,a"
WAIT_LOG_PERIOD_S = 5.0       # while holding for the first command: one log line this often
ABORT_CHECK_PERIOD_NS = NS_PER_S  # realtime: distance to the reference checked this often (lockstep: every 20 steps)


def specs() -> list[Spec]:
    s = vehicle_specs(read_only=True)
    s += [
        Spec("substeps", DEFAULT_SUBSTEPS, "RK4 substeps per integration step", 1, 1000, True),
        Spec("plant_model", "linear", "the simulated vehicle: " + " | ".join(P.PLANT_MODELS) + " (docs/plants.md)",
             read_only=True, choices=P.PLANT_MODELS),
        Spec("plant_params", "", "plant options: a YAML file, a CommonRoad set 1|2|3 or a Pacejka surface "
             "dry|wet|snow|ice ('' = config/plants/<plant_model>.yaml)", read_only=True),
        Spec("mode", DEFAULT_MODE, "realtime (node clock; default) | lockstep (simulated time: the plant "
             "publishes /clock)", read_only=True, choices=MODES),
        Spec("scenario", DEFAULT_SCENARIO, "scenario (ramp, parabola, u_shape, lane_change) or a path CSV: "
             "gives the initial state and the default duration", read_only=True),
        Spec("speed", 0.0, "path speed [m/s] for an untimed CSV path (0 = none)", 0.0, 200.0, True),
        Spec("initial_state", [0.0], "initial [Vx, Vy, psi, psidot, X, Y]; [0.0] = the scenario start",
             read_only=True),
        Spec("duration", 0.0, "run length [s] from the time origin t0 (simulated in lockstep, node clock in "
             "realtime); 0 = the scenario's", 0.0, 1e6, True),
        Spec("ts", 0.05, "lockstep control period [s] (must equal the controller's ts)", *P.MPC_RANGES["ts"][:2],
             True),
        Spec("integration_rate", 200.0, "realtime integration rate [Hz]", 1.0, 10000.0, True),
        Spec("publish_rate", 100.0, "realtime state publishing rate [Hz] (also while holding for the first "
             "command)", 1.0, 10000.0, True),
        Spec("start_time_ns", 0, "lockstep: the time origin t0 [ns] on the node clock; 0 = the wall clock at "
             "the plant's start rounded to a whole second. realtime: must be 0 (t0 = the first command's "
             "arrival)", read_only=True),
        Spec("trajectory_csv", "", "write the trajectory (t_ns, states, inputs) here at the end ('' = no)",
             read_only=True),
        Spec("abort_error_m", 100.0, "end the run as failed (exit 3) when more than this from the reference "
             "(0 = never), as lpv_mpc_av.sim.simulate does", 0.0, 1e9, True),
        Spec("resend_period", 0.5, "lockstep: re-send the state after this many wall seconds without a "
             "command", 0.01, 60.0),
        Spec("start_subscribers", 1, "realtime: vehicle/start subscribers (the reference node) to wait for "
             "before publishing the held state (so before the first command), so the reference follows t0 at "
             "once; 0 = do not wait (a reference source of your own that does not use vehicle/start)", 0, 100,
             True),
        Spec("start_settle", 1.0, "realtime: wall seconds the vehicle/start subscribers must have been matched "
             "before the plant publishes the held state (and so gets its first command): DDS discovery is not "
             "symmetric, the reference may learn of the plant later than the plant of it", 0.0, 60.0, True),
        Spec("min_subscribers", 1, "vehicle/state subscribers to wait for before sending the first state "
             "(lockstep) or publishing the held state (realtime): the controller, and a recorder that must hold "
             "every state of the run", 0, 100, True),
        Spec("start_delay", 0.0, "lockstep: wall seconds to wait once the subscribers are there", 0.0, 600.0,
             True),
        Spec("frame_id", "map", "frame of the pose (and of vehicle/start)", read_only=True),
        Spec("child_frame_id", "base_link", "frame of the twist", read_only=True),
        command_type_spec(),
    ]
    return s


def format_row(t_ns: int, x, u) -> str:
    return ",".join([str(int(t_ns))] + [repr(float(v)) for v in x] + [repr(float(v)) for v in u])


def write_trajectory(path, rows, aborted: str = "", info: dict | None = None) -> None:
    """rows: (t_ns, x (6,), u (2,)); the last state has u = (nan, nan). ``info`` and ``aborted``
    become ``# key: value`` lines at the end."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        f.write(CSV_HEADER + "\n")
        for t_ns, x, u in rows:
            f.write(format_row(t_ns, x, u) + "\n")
        for k, val in (info or {}).items():
            f.write(f"# {k}: {val}\n")
        if aborted:
            f.write(f"# aborted: {aborted}\n")
    tmp.replace(path)


def trajectory_info(path) -> dict:
    """The ``# key: value`` lines of a trajectory CSV (origin_ns, aborted, loop_wall_s, hold_wall_s,
    resends, mode, ...), as strings."""
    out = {}
    for line in pathlib.Path(path).read_text().splitlines():
        if line.startswith("# ") and ":" in line:
            k, val = line[2:].split(":", 1)
            out[k.strip()] = val.strip()
    return out


def read_trajectory(path):
    """(t_ns int64 (N,), states (N, 6), inputs (N-1, 2), aborted str) of a trajectory CSV.
    Stamps are on the node clock: subtract the ``origin_ns`` of :func:`trajectory_info` (or the
    first stamp) for times relative to the run's start."""
    import numpy as np
    t, xs, us, aborted = [], [], [], ""
    for line in pathlib.Path(path).read_text().splitlines()[1:]:
        if line.startswith("# aborted:"):
            aborted = line.split(":", 1)[1].strip()
            continue
        if not line or line.startswith("#"):
            continue
        parts = line.split(",")
        t.append(int(parts[0]))
        xs.append([float(v) for v in parts[1:7]])
        us.append([float(v) for v in parts[7:9]])
    return (np.array(t, dtype=np.int64), np.array(xs, dtype=float).reshape(-1, 6),
            np.array(us[:-1], dtype=float).reshape(-1, 2), aborted)


def wall_origin_ns(now_ns: int | None = None) -> int:
    """The lock-step default origin: the wall clock rounded to a whole second (never 0)."""
    now_ns = time.time_ns() if now_ns is None else int(now_ns)
    return max(NS_PER_S, (now_ns + NS_PER_S // 2) // NS_PER_S * NS_PER_S)


class PlantNode(Node):
    """The simulated vehicle; see the module docstring. ``exit_code`` is set when the run ends."""

    def __init__(self, *, context=None, **kwargs):
        super().__init__(NODE_NAME, context=context, **kwargs)
        self.exit_code = None
        v = declare(self, specs())
        try:
            self.vehicle = P.VehicleParams(**{k: v[k] for k in P.VEHICLE_KEYS})
        except P.ParameterError as exc:
            raise ConfigError(str(exc)) from None
        try:
            self.reference = make_reference(v["scenario"], speed=v["speed"] or None)
        except ReferenceError as exc:
            raise ConfigError(str(exc)) from None
        x0 = v["initial_state"]
        if x0 == [0.0] or not x0:
            x0 = [float(e) for e in self.reference.initial_state()]
        elif len(x0) != 6 or not all(math.isfinite(e) for e in x0):
            raise ConfigError(f"initial_state needs 6 finite values [Vx, Vy, psi, psidot, X, Y], got {x0}")
        self.plant = self.make_plant(x0, v)
        self.mode = v["mode"]
        self.duration = float(v["duration"] or self.reference.sim_time)
        try:
            self.ts_ns = P.MPCSettings(ts=v["ts"]).ts_ns
        except P.ParameterError as exc:
            raise ConfigError(str(exc)) from None
        self.ts = self.ts_ns / NS_PER_S
        self.csv = v["trajectory_csv"]
        self.abort_error_m = v["abort_error_m"]
        self.frame_id, self.child_frame_id = v["frame_id"], v["child_frame_id"]
        self.rows = []
        self.aborted = ""
        self.u_hold = (0.0, self.vehicle.mu * self.vehicle.g)
        self.state_buf = Odometry()
        self.bad_commands = 0
        self.origin_ns = None         # t0: fixed at the shared start (lockstep: known, sent at the first command)
        self.started = False          # vehicle/start published, integrating
        self.t_up = time.monotonic()  # node built
        self.t_wall0 = None           # wall (monotonic) time of the start
        self.last_wait_log = self.t_up
        self.resends = 0
        qos_errors = dict(incompatible_qos=self._incompatible_qos)
        self.state_pub = self.create_publisher(Odometry, C.STATE, Q.offered(T.STATE),
                                               event_callbacks=PublisherEventCallbacks(**qos_errors))
        self.start_pub = self.create_publisher(Header, START, Q.offered(T.START),
                                               event_callbacks=PublisherEventCallbacks(**qos_errors))
        cmd_type, self.read_command = command_reader(v["command_type"], self.vehicle)
        self.create_subscription(cmd_type, C.COMMAND, self.on_command, Q.requested(T.COMMAND),
                                 event_callbacks=SubscriptionEventCallbacks(**qos_errors))
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        start_ns = int(v["start_time_ns"])
        if start_ns < 0:
            raise ConfigError(f"start_time_ns must not be negative, got {start_ns}")
        if self.mode == "lockstep":
            if self.get_parameter("use_sim_time").value:
                self.get_logger().warning("use_sim_time is true, but in lockstep the plant owns /clock: "
                                          "its stamps come from its own step counter")
            self.clock_pub = self.create_publisher(ClockMsg, C.CLOCK, Q.offered(T.CLOCK))
            self.origin_ns = start_ns or wall_origin_ns()
            self.steps = int(round(self.duration * NS_PER_S / self.ts_ns))
            self.k = 0
            self.waiting = False          # a state is out, its command not yet in
            self.sending = False          # the t0 state is being sent (the controller is there)
            self.min_subscribers = v["min_subscribers"]
            self.start_delay = v["start_delay"]
            self.ready_since = None
            self.last_pub = 0.0
            self.clock_subs = 0
            self.clock_pub.publish(C.clock_msg(self.origin_ns))  # sim-time nodes get t0 at once
            self.create_timer(0.02, self.lockstep_tick, clock=self.steady)
            self.get_logger().info(
                f"lockstep: {self.plant_cfg.label()}, {self.reference.name}, {self.steps} steps of {self.ts:g} s ({self.duration:g} s) "
                f"from t0 = {self.origin_ns / NS_PER_S:.3f} s, x0 = {[round(e, 4) for e in self.plant.x]}; "
                f"holding at t0 until the first command on {self.resolve_topic_name(C.COMMAND)}")
        else:
            if start_ns:
                raise ConfigError("start_time_ns is for lockstep; in realtime the time origin is the first "
                                  "command's arrival (leave it 0)")
            self.t_state_ns = None
            self.next_check_ns = None
            self.start_subscribers = v["start_subscribers"]
            self.start_settle = v["start_settle"]
            self.min_subscribers = v["min_subscribers"]
            self.start_ready_since = None  # wall time since the vehicle/start subscribers are matched
            self.start_acked = None        # wall seconds from the start until every subscriber acknowledged it
            self.create_timer(1.0 / v["integration_rate"], self.integrate)
            self.create_timer(1.0 / v["publish_rate"], self.publish_realtime)
            self.get_logger().info(
                f"realtime: {self.plant_cfg.label()}, {self.reference.name}, {self.duration:g} s from the first command, integrating at "
                f"{v['integration_rate']:g} Hz, publishing at {v['publish_rate']:g} Hz; holding at the initial "
                f"state until the first command on {self.resolve_topic_name(C.COMMAND)}")
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def make_plant(self, x0, v):
        """The simulated vehicle (one place builds it): av_plant_sim.plants.make_plant."""
        try:
            self.plant_cfg = P.plant_config(v["plant_model"], v["plant_params"] or None)
        except P.ParameterError as exc:
            raise ConfigError(str(exc)) from None
        try:
            return make_plant(self.plant_cfg, self.vehicle, x0, substeps=v["substeps"])
        except (PlantDomainError, ValueError) as exc:
            raise ConfigError(f"initial_state: {exc}") from None

    # -------------------------------------------------------------- parameters, QoS events
    def _on_set_parameters(self, parameters):
        for p in parameters:
            if p.name == "use_sim_time":
                return SetParametersResult(
                    successful=False, reason=f"use_sim_time cannot change while the plant runs (mode {self.mode}: "
                    + ("the plant owns /clock" if self.mode == "lockstep" else "the run's times are on the node "
                       "clock") + "); restart the node to change it")
        return SetParametersResult(successful=True)

    def _incompatible_qos(self, event):
        self.get_logger().error(
            f"incompatible QoS with a peer ({qos_policy_name_from_kind(event.last_policy_kind)}, "
            f"{event.total_count} so far): see docs/running_nodes.md for each topic's QoS")

    # -------------------------------------------------------------- the shared start
    def start(self, origin_ns: int) -> None:
        """Fix t0, publish vehicle/start, begin the run."""
        self.origin_ns = int(origin_ns)
        self.started = True
        self.t_wall0 = time.monotonic()
        msg = Header(frame_id=self.frame_id)
        C.set_stamp(msg.stamp, self.origin_ns)
        self.start_pub.publish(msg)
        self.get_logger().info(
            f"started: t0 = {self.origin_ns // NS_PER_S}.{self.origin_ns % NS_PER_S:09d} s (published on {self.resolve_topic_name(START)}) "
            f"after holding {self.t_wall0 - self.t_up:.2f} s for the first command")

    def log_waiting(self, what: str) -> None:
        now = time.monotonic()
        if now - self.last_wait_log >= WAIT_LOG_PERIOD_S:
            self.last_wait_log = now
            self.get_logger().info(f"holding at the initial state for {now - self.t_up:.0f} s: {what}")

    # -------------------------------------------------------------- lockstep
    def t_k(self) -> int:
        return self.origin_ns + self.k * self.ts_ns

    def publish_step(self):
        t = self.t_k()
        # the state first: the controller answers it (its clock only serves the staleness check)
        self.state_pub.publish(C.state_msg(t, self.plant.x, self.frame_id, self.child_frame_id, self.state_buf))
        self.clock_pub.publish(C.clock_msg(t))
        self.last_pub = time.monotonic()
        self.waiting = True

    def lockstep_tick(self):
        if self.exit_code is not None:
            return
        if not self.sending:
            subs = self.clock_pub.get_subscription_count()
            if subs > self.clock_subs or time.monotonic() - self.last_pub > self.resend_period():
                self.clock_pub.publish(C.clock_msg(self.origin_ns))  # a new sim-time node gets t0
                self.last_pub = time.monotonic()
            self.clock_subs = subs
            n_sub = self.state_pub.get_subscription_count()
            n_cmd = self.count_publishers(C.COMMAND)
            ready = n_sub >= self.min_subscribers and n_cmd >= 1
            if not ready:
                self.ready_since = None
                self.log_waiting(f"waiting for the controller ({n_sub} of {self.min_subscribers} "
                                 f"{self.resolve_topic_name(C.STATE)} subscribers, {n_cmd} "
                                 f"{self.resolve_topic_name(C.COMMAND)} publishers)")
                return
            if self.ready_since is None:
                self.ready_since = time.monotonic()
            if time.monotonic() - self.ready_since < self.start_delay:
                return
            self.sending = True
            self.get_logger().info("controller found: sending the t0 state")
            if self.steps == 0:
                self.start(self.origin_ns)
                self.finish()
                return
            self.publish_step()
            return
        if self.waiting and time.monotonic() - self.last_pub > self.resend_period():
            self.resends += 1
            if not self.started:
                self.log_waiting("the t0 state is out, no command for it yet (the controller may still be "
                                 "starting: the first numba compile takes a while)")
            self.publish_step()

    def resend_period(self) -> float:
        return self.get_parameter("resend_period").value

    def on_command(self, msg):
        try:
            t_ns, u = self.read_command(msg, self.plant.x)
        except C.ConversionError as exc:
            self.bad_commands += 1
            self.get_logger().warning(f"ignored command: {exc}", throttle_duration_sec=1.0)
            return
        if self.exit_code is not None:
            return
        if self.mode == "realtime":
            if not self.started and not self.start_ready():
                self.log_waiting(f"a command arrived, but {self.resolve_topic_name(START)} has "
                                 f"{self.start_pub.get_subscription_count()} of {self.start_subscribers} subscribers "
                                 f"(matched for {self.start_settle:g} s): the reference node would not learn t0 "
                                 "(start_subscribers:=0 if your reference does not use vehicle/start)")
                return  # held: discovery is still going on
            self.u_hold = (float(u[0]), float(u[1]))
            if not self.started:
                t0 = self.get_clock().now().nanoseconds
                self.t_state_ns = t0
                self.next_check_ns = t0 + ABORT_CHECK_PERIOD_NS
                self.start(t0)
                self.rows.append((t0, self.plant.x, self.u_hold))
                self.state_pub.publish(C.state_msg(t0, self.plant.x, self.frame_id, self.child_frame_id,
                                                   self.state_buf))
            return
        if not (self.sending and self.waiting) or t_ns != self.t_k():
            return  # a duplicate or a stale command
        if not self.started:
            self.start(self.origin_ns)
        self.waiting = False
        self.advance(u)

    def advance(self, u):
        k = self.k
        x = self.plant.x
        self.rows.append((self.t_k(), x, (float(u[0]), float(u[1]))))
        try:
            self.plant.step(u, self.ts)
        except PlantDomainError as exc:
            self.aborted = f"plant left its domain at t = {(k + 1) * self.ts:.2f} s: {exc}"
            self.finish()
            return
        self.k = k + 1
        if self.abort_error_m and k % 20 == 0:
            self.check_divergence((k + 1) * self.ts)
        if self.k >= self.steps or self.aborted:
            self.finish()
            return
        self.publish_step()

    def check_divergence(self, t_rel: float) -> None:
        """Set ``aborted`` when the vehicle is more than abort_error_m from the reference at t_rel."""
        ref = self.reference.sample([t_rel])
        x = self.plant.x
        if math.hypot(x[4] - ref.x[0], x[5] - ref.y[0]) > self.abort_error_m:
            self.aborted = f"diverged: more than {self.abort_error_m} m from the reference at t = {t_rel:.2f} s"

    def finish(self):
        lock = self.mode == "lockstep"
        t = self.t_k() if lock else (self.t_state_ns if self.t_state_ns is not None else self.origin_ns)
        if lock:
            self.rows.append((t, self.plant.x, (math.nan, math.nan)))
        elif not self.rows or self.rows[-1][0] != t:
            self.rows.append((t, self.plant.x, self.u_hold))
        self.state_pub.publish(C.state_msg(t, self.plant.x, self.frame_id, self.child_frame_id, self.state_buf))
        if lock:
            self.clock_pub.publish(C.clock_msg(t))
        self.waiting = False
        wall = time.monotonic() - (self.t_wall0 or time.monotonic())
        sim = (t - self.origin_ns) / NS_PER_S
        if self.csv:
            write_trajectory(self.csv, self.rows, self.aborted, info=self.info(wall))
        try:  # the last state is already delivered (shared memory); give acks a moment
            self.state_pub.wait_for_all_acked(Duration(seconds=0.3))
        except Exception:  # noqa: BLE001 - best effort before exiting
            pass
        extra = f", {sim / wall:.1f}x real time" if lock and wall > 0 else ""
        summary = (f"t = {sim:.3f} s of {self.duration:g} s ({len(self.rows) - 1} steps, {wall:.2f} s wall{extra}"
                   + (f", {self.resends} states re-sent" if lock else "") + ")"
                   + (f"; trajectory in {self.csv}" if self.csv else ""))
        if self.aborted:
            self.get_logger().error(f"run FAILED at {summary}: {self.aborted} (exit {EXIT_RUN_FAILED})")
            self.exit_code = EXIT_RUN_FAILED
        else:
            self.get_logger().info(f"run over at {summary}")
            self.exit_code = EXIT_OK

    def info(self, wall: float) -> dict:
        extra = {"start_acked_s": self.start_acked} if self.mode == "realtime" else {}
        return {**extra, "mode": self.mode, "origin_ns": self.origin_ns, "duration_s": self.duration,
                "loop_wall_s": wall, "hold_wall_s": (self.t_wall0 or time.monotonic()) - self.t_up,
                "resends": self.resends, "bad_commands": self.bad_commands}

    # -------------------------------------------------------------- realtime
    def start_ready(self) -> bool:
        """realtime: vehicle/state has min_subscribers matched, and vehicle/start its subscribers,
        matched for start_settle seconds."""
        if self.state_pub.get_subscription_count() < self.min_subscribers:
            self.start_ready_since = None
            return False
        if not self.start_subscribers:
            return True
        if self.start_pub.get_subscription_count() < self.start_subscribers:
            self.start_ready_since = None
            return False
        now = time.monotonic()
        if self.start_ready_since is None:
            self.start_ready_since = now
        return now - self.start_ready_since >= self.start_settle

    def check_start_acked(self) -> None:
        if self.start_acked is not None or not self.start_subscribers:
            return
        since = time.monotonic() - self.t_wall0
        if self.start_pub.wait_for_all_acked(Duration(seconds=0)):
            self.start_acked = since
            if since > 0.2:
                self.get_logger().warning(f"{self.resolve_topic_name(START)} was acknowledged {since:.2f} s after t0: "
                                          "until then the reference's windows started at their own time")
        elif since > 1.0 and not getattr(self, "_ack_warned", False):
            self._ack_warned = True
            self.get_logger().warning(f"{self.resolve_topic_name(START)} not acknowledged {since:.1f} s after t0")

    def integrate(self):
        if self.exit_code is not None or not self.started or self.aborted:
            return
        now = self.get_clock().now().nanoseconds
        if now <= self.t_state_ns:
            return
        try:
            self.plant.step(self.u_hold, (now - self.t_state_ns) / NS_PER_S)
        except PlantDomainError as exc:
            self.aborted = f"plant left its domain at t = {(now - self.origin_ns) / NS_PER_S:.2f} s: {exc}"
            self.finish()
            return
        self.t_state_ns = now
        if self.abort_error_m and now >= self.next_check_ns:
            self.next_check_ns = now + ABORT_CHECK_PERIOD_NS
            self.check_divergence((now - self.origin_ns) / NS_PER_S)
            if self.aborted:
                self.finish()
                return
        if now - self.origin_ns >= self.duration * NS_PER_S:
            self.finish()

    def publish_realtime(self):
        if self.exit_code is not None:
            return
        if not self.started:  # holding: the initial state, stamped now
            if not self.start_ready():
                # no state yet, so no controller winds up against a vehicle that does not move
                self.log_waiting(f"waiting for {self.resolve_topic_name(C.STATE)} to have {self.min_subscribers} "
                                 f"subscriber(s) ({self.state_pub.get_subscription_count()} now) and "
                                 f"{self.resolve_topic_name(START)} {self.start_subscribers} "
                                 f"for {self.start_settle:g} s (the reference node; "
                                 f"{self.start_pub.get_subscription_count()} now) before publishing the state")
                return
            t = self.get_clock().now().nanoseconds
            self.state_pub.publish(C.state_msg(t, self.plant.x, self.frame_id, self.child_frame_id,
                                               self.state_buf))
            n_cmd = self.count_publishers(C.COMMAND)
            self.log_waiting(f"no command on {self.resolve_topic_name(C.COMMAND)} yet ({n_cmd} publishers; "
                             f"{self.state_pub.get_subscription_count()} {self.resolve_topic_name(C.STATE)} "
                             "subscribers)")
            return
        self.check_start_acked()
        t = self.t_state_ns
        if self.rows and self.rows[-1][0] == t:
            return
        self.rows.append((t, self.plant.x, self.u_hold))
        self.state_pub.publish(C.state_msg(t, self.plant.x, self.frame_id, self.child_frame_id, self.state_buf))

    def close(self):
        if self.exit_code is None and self.csv:
            rows = list(self.rows)
            if self.mode == "lockstep" and self.started:
                rows.append((self.t_k(), self.plant.x, (math.nan, math.nan)))
            wall = time.monotonic() - self.t_wall0 if self.t_wall0 else 0.0
            write_trajectory(self.csv, rows, self.aborted or ("stopped by a signal" if self.started else
                                                              "stopped by a signal before the start"),
                             info=self.info(wall))


def main(argv=None) -> int:
    return node_main(NODE_NAME, __doc__, specs(), lambda context, stop: PlantNode(context=context), argv)


if __name__ == "__main__":
    sys.exit(main())
