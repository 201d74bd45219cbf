"""The ``controller`` node: :class:`lpv_mpc_controller.core.ControllerCore` on ROS 2.

Subscribes ``vehicle/state`` (nav_msgs/Odometry; BEST_EFFORT/VOLATILE depth 10) and
``reference/path`` (nav_msgs/Path; RELIABLE/VOLATILE depth 1): both match reliable and
best-effort, volatile and transient-local publishers, and both are overridable with ROS's QoS
override parameters (``qos_overrides./vehicle/state.subscription.reliability`` ...).
Publishes ``control/command`` (sensor_msgs/JointState stamped with the state it answers, or the
``command_type``'s message: docs/commands.md),
``controller/predicted_path`` (the MPC's predicted horizon, pose i stamped t + i Ts),
``controller/debug`` (diagnostic_msgs/DiagnosticArray: the per-step figures, one per step) and
``/diagnostics`` (the status ``<node>: mpc`` at about 1 Hz of node clock and at once when its
level changes). docs/controller_node.md has the full contract.

Modes (parameter ``mode``, read-only, default ``realtime``):
- ``realtime``: a timer at 1/Ts computes from the latest state and path; a step that ends after
  its period is a deadline miss; a state older than ``state_timeout`` gets the safe command.
- ``lockstep``: one step per state (simulated time, ``use_sim_time`` set by the node): the
  command for the state stamped t_k is computed as soon as that state AND a reference window
  covering [t_k, t_k + (Np+1) Ts] are there. A re-sent state (same stamp) gets the same command.

Start: no command until the first usable state and reference (WARN naming what is missing, about
once a second; ERROR after ``lockstep_wait`` / ``start_timeout`` wall seconds counted from the
FIRST receive of the state). After the first command, unusable input gives the safe command.
A state older than the latest one is dropped (WARN, counted); a state more than
``future_tolerance`` ahead of the node clock is refused alone (WARN, counted). Any exception in
a step gives the safe command, an ERROR and an ``internal_errors`` count; the node stays up.
"""
from __future__ import annotations

import collections
import json
import math
import os
import pathlib
import sys
import time
import traceback
from dataclasses import dataclass

import numpy as np
import rclpy.node
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, qos_policy_name_from_kind
from rclpy.qos_overriding_options import QoSOverridingOptions

from av_foundation.ros import conv as C
from av_foundation.ros import qos as Q
from av_foundation.ros import topics as T
from av_foundation.ros.commands import CommandPublisher, command_type_spec
from av_foundation.msg_math import NS_PER_S
from av_foundation.ros.params import (ConfigError, Spec, controller_config, controller_specs, declare, node_main,
                                   weights_from_parameters)
from lpv_mpc_controller.core import ERROR, OK, WARN, Command, ControllerCore

NODE_NAME = "controller"
LOCKSTEP, REALTIME = "lockstep", "realtime"
MODES = (REALTIME, LOCKSTEP)
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}
COMPONENT = "mpc"                 # /diagnostics status: "<fully qualified node name>: mpc"
FAULT_ENV = "LPV_MPC_CONTROLLER_FAULT"
HELD_MAX = 1000                   # states kept while waiting for the first /clock or a reference
PATHS_KEPT = 64                   # lockstep: recent paths searched for one covering a queued state


def _rel(name: str) -> str:
    """Relative topic name (so ``__ns`` namespaces it); same resolved name without a namespace."""
    return name.lstrip("/")


STATE_TOPIC = _rel(T.STATE)
REFERENCE_TOPIC = _rel(T.REFERENCE)
COMMAND_TOPIC = _rel(T.COMMAND)
PREDICTED_TOPIC = _rel(T.PREDICTED)
DEBUG_TOPIC = _rel(getattr(T, "DEBUG", None) or getattr(T, "CONTROLLER_DEBUG", None) or "controller/debug")
DIAGNOSTICS_TOPIC = "/diagnostics"  # absolute: the diagnostic aggregator listens there

# QoS contract (docs/controller_node.md, av_foundation.ros.topics): state best effort (matches
# every odometry publisher), path reliable + volatile (matches default-QoS and transient-local
# planners), outputs reliable; the subscriptions' QoS can be overridden.
def state_qos():
    return Q.requested(T.STATE)


def path_qos():
    return Q.requested(T.REFERENCE)


def out_qos():
    return Q.profile(T.RELIABLE)




def node_specs() -> list[Spec]:
    return [
        Spec("mode", REALTIME, "realtime (timer at 1/ts, node clock) | lockstep (one step per state, "
             "simulated time: the node sets use_sim_time)", read_only=True, choices=MODES),
        Spec("state_timeout", 0.5, "realtime, after the first command: a state older than this [s, node clock] gets "
             "the safe command", 1e-3, 3600.0),
        Spec("lockstep_wait", 5.0, "lockstep: wall seconds, from the FIRST receive of a state, to wait for a "
             "reference covering its horizon; then the safe command (ERROR; before the first command: ERROR, "
             "no command)", 0.01, 3600.0),
        Spec("start_timeout", 10.0, "realtime: wall seconds from the first received state without a usable "
             "state and reference before the start-up WARN becomes an ERROR", 0.01, 3600.0),
        Spec("future_tolerance", 0.5, "a state stamped more than this [s] ahead of the node clock is refused "
             "alone (WARN; lockstep: at least 2 ts)", 0.0, 3600.0),
        Spec("safe_decel", -1.0, "acceleration the safe command ramps to [m/s^2]", -20.0, 0.0),
        Spec("publish_prediction", True, "publish controller/predicted_path"),
        Spec("diagnostic_period", 1.0, "node-clock seconds between /diagnostics statuses (also sent at once "
             "on every level change)", 0.05, 3600.0),
        Spec("summary_json", "", "write the run's diagnostic counters here on shutdown ('' = no)", read_only=True),
        Spec("frame_id", "", "frame of the predicted path ('' = the reference path's frame)", read_only=True),
        Spec("path_frame", "", "required frame_id of reference/path ('' = accept the path's frame)",
             read_only=True),
        Spec("state_frame", "", "required header.frame_id of vehicle/state ('' = the reference path's frame); "
             "no tf2 here: a mismatch is an ERROR, not a transform", read_only=True),
        command_type_spec(),
    ]


def specs() -> list[Spec]:
    return controller_specs() + node_specs()


RUNTIME_PARAMS = ("state_timeout", "lockstep_wait", "start_timeout", "future_tolerance", "safe_decel",
                  "publish_prediction", "diagnostic_period")


def warm_up(cfg) -> None:
    """A few steps of a throw-away core on a straight line, so the first real step does not pay
    for first-call costs (imports, OSQP set-up paths): they would count as deadline misses."""
    from av_foundation.waypoints import Waypoints
    core = ControllerCore(cfg)
    ts_ns = cfg.mpc.ts_ns
    n = cfg.mpc.horizon + 8
    t = np.arange(n, dtype=np.int64) * ts_ns
    v = 10.0
    wp = Waypoints(t_ns=t, x=v * t / NS_PER_S, y=np.zeros(n), yaw=np.zeros(n))
    for k in range(3):
        core.compute(k * ts_ns, np.array([v, 0.0, 0.0, 0.0, v * k * ts_ns / NS_PER_S, 0.0]), wp)


class InjectedFault(RuntimeError):
    """Raised by :class:`FaultInjector` (tests of the node's exception handling)."""


class FaultInjector:
    """Test hook on a real code path: ``LPV_MPC_CONTROLLER_FAULT="step@3,path@2"`` makes the 3rd
    control step and the 2nd path decoding raise :class:`InjectedFault` (``step@*``: every one).
    Unset (the normal case) it does nothing."""

    def __init__(self, spec: str = ""):
        self.at: dict[str, set | str] = {}
        self.calls: dict[str, int] = {}
        for part in filter(None, (p.strip() for p in spec.split(","))):
            where, _, k = part.partition("@")
            if k == "*":
                self.at[where] = "*"
            else:
                ks = self.at.setdefault(where, set())
                if isinstance(ks, set):
                    ks.add(int(k))

    def __bool__(self) -> bool:
        return bool(self.at)

    def maybe_raise(self, where: str) -> None:
        if not self.at:
            return
        k = self.calls[where] = self.calls.get(where, 0) + 1
        ks = self.at.get(where)
        if ks == "*" or (isinstance(ks, set) and k in ks):
            raise InjectedFault(f"injected fault in {where} #{k} ({FAULT_ENV})")


@dataclass
class StateIn:
    t_ns: int
    x: np.ndarray
    frame: str
    t_first: float     # perf_counter of the first receive of this stamp
    t_recv: float      # perf_counter of the latest receive


def _fmt_s(t_ns) -> str:
    return f"{t_ns / NS_PER_S:.3f} s"


class ControllerNode(rclpy.node.Node):
    """The controller node (ros2/examples style: built by :func:`main` through ``node_main``)."""

    def __init__(self, context=None, stop=None, *, node_name: str = NODE_NAME, **node_kwargs):
        super().__init__(node_name, context=context, **node_kwargs)
        self.exit_code = None
        self.stop = stop
        v = declare(self, specs())
        self.cfg = controller_config({k: v[k] for k in v if k not in {s.name for s in node_specs()}})
        self.mode = v["mode"]
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        if self.mode == LOCKSTEP and not self.sim_time:
            self.get_logger().info("lockstep runs on the plant's /clock: setting use_sim_time")
            self.set_parameters([Parameter("use_sim_time", value=True)])
            self.sim_time = True
        self.p = {k: v[k] for k in RUNTIME_PARAMS}
        warm_up(self.cfg)
        # the wall-clock time budget binds in real time only (lock-step stays deterministic)
        self.core = ControllerCore(self.cfg, safe_decel=v["safe_decel"], realtime=self.mode == REALTIME)
        self.weights = self.cfg.weights
        s = self.cfg.mpc
        self.ts_ns = s.ts_ns
        # the horizon reference spans [t + delay, t + delay + (Np + 1) Ts] (actuation_delay: core.py)
        self.cover_ns = (s.horizon + 1) * s.ts_ns + int(round(s.actuation_delay * 1e9))
        self.summary_path = v["summary_json"]
        self.frame_id = v["frame_id"]
        self.expect_path_frame = v["path_frame"]
        self.expect_state_frame = v["state_frame"]
        self.faults = FaultInjector(os.environ.get(FAULT_ENV, ""))
        if self.faults:
            self.get_logger().warning(f"{FAULT_ENV} is set ({os.environ[FAULT_ENV]}): faults will be injected")
        self.fqn = self.get_fully_qualified_name()
        self.status_name = f"{self.fqn}: {COMPONENT}"
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        # inputs and state
        self.waypoints = None
        self.path_frame_id = None
        self.recent_paths = collections.deque(maxlen=PATHS_KEPT)  # lockstep: (waypoints, frame), newest last
        self.step_path = None                 # the (waypoints, frame) the current step uses
        self.last_raw_path = None
        self.queue: list[StateIn] = []        # lockstep: states waiting for their command, oldest first
        self.latest: StateIn | None = None    # realtime: the latest accepted state
        self.held: list[StateIn] = []         # states received before the first /clock, in order
        self.latest_stamp = None              # newest accepted state stamp (ordering rule)
        self.last_used = None                 # stamp of the latest state a command answered
        self.last_cmd = None
        self.first_state_wall = None          # perf_counter of the first received state
        self.wait_reason = None               # why there is no command yet (None once started)
        self.wait_since = None                # perf_counter the wait bound counts from
        self.wait_level = WARN
        # counters (in /diagnostics and the summary)
        self.n = {"steps": 0, "ok": 0, "warn": 0, "error": 0, "safe": 0, "fallback": 0, "qp_failures": 0,
                  "deadline_misses": 0, "resent": 0, "waits": 0, "wait_timeouts": 0, "bad_paths": 0,
                  "weight_changes": 0, "no_new_state": 0, "states": 0, "paths": 0, "out_of_order": 0,
                  "duplicates": 0, "future_states": 0, "superseded": 0, "frame_errors": 0,
                  "internal_errors": 0, "qos_incompatible": 0, "status_published": 0, "duplicate_paths": 0}
        self.latency_ms = math.nan
        self.latency_max_ms = 0.0
        self.step_ms_max = 0.0
        self.solve_ms_sum = 0.0
        self.tick0 = None
        self.tick_n = 0
        # status (/diagnostics)
        self.level, self.message = WARN, "starting: no state or reference yet"
        self.published_level = None
        self.last_status_node_ns = None
        self.last_status_wall = -math.inf
        self.status_dirty = False
        self.report = None                     # (level, message) the next status carries
        self.last_warn = self.last_error = ""  # the latest of each (a status shows only the current one)
        self.log_last: dict[str, float] = {}
        # parameters: validated on set, applied after set (registered after the declarations)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        # topics
        self.cmd_pub = CommandPublisher(self, v["command_type"], COMMAND_TOPIC, None, C.BASE_FRAME,
                                        self.cfg.vehicle, create=self._publisher)
        self.pred_pub = self._publisher(Path, PREDICTED_TOPIC)
        self.debug_pub = self._publisher(DiagnosticArray, DEBUG_TOPIC)
        self.diag_pub = self._publisher(DiagnosticArray, DIAGNOSTICS_TOPIC)
        self.state_sub = self._subscription(Odometry, STATE_TOPIC, self.on_state, state_qos())
        self.path_sub = self._subscription(Path, REFERENCE_TOPIC, self.on_path, path_qos(), raw=True)
        self.state_topic, self.path_topic = self.state_sub.topic_name, self.path_sub.topic_name
        # A volatile subscription misses the path a transient-local publisher (the reference node,
        # a planner latching a static path) sent before it matched; in lock-step the reference
        # may not send another before the clock moves. Until the first path arrives, a second,
        # transient-local subscription fetches that latched path (it cannot match volatile
        # publishers: its incompatibility events are expected and not reported).
        self.late_path_sub = None
        if self.path_sub.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL:
            late = path_qos()
            late.durability = DurabilityPolicy.TRANSIENT_LOCAL
            self.late_path_sub = self.create_subscription(
                Path, REFERENCE_TOPIC, self.on_path, late, raw=True,
                event_callbacks=SubscriptionEventCallbacks(incompatible_qos=lambda _info: None))
        self.clock_seen, self.clock_sub, self.clock_floor_ns = False, None, 0
        if self.sim_time:
            self.watch_clock()
        if self.mode == REALTIME:
            self.create_timer(s.ts, self.on_tick)
        self.create_timer(0.1, self.on_wall_tick, clock=self.steady)
        self.get_logger().info(
            f"{self.cfg.formulation} ({self.mode}): Ts = {s.ts:g} s, Np = {s.horizon}, Nc = "
            f"{s.control_horizon}, q = {list(self.weights.q)}, r = {list(self.weights.r)}; "
            f"{self.state_topic} {self._qos_text(self.state_sub)}, {self.path_topic} {self._qos_text(self.path_sub)}")

    # -------------------------------------------------------------- set-up helpers
    def _qos_text(self, ent) -> str:
        q = ent.qos_profile
        return f"({q.reliability.name.lower()}, {q.durability.name.lower()}, depth {q.depth})"

    def _publisher(self, msg_type, topic):
        cb = PublisherEventCallbacks(incompatible_qos=lambda info, t=topic: self._incompatible(t, "publisher", info))
        return self.create_publisher(msg_type, topic, out_qos(), event_callbacks=cb)

    def _subscription(self, msg_type, topic, callback, qos, raw=False):
        cb = SubscriptionEventCallbacks(
            incompatible_qos=lambda info, t=topic: self._incompatible(t, "subscription", info))
        try:
            return self.create_subscription(msg_type, topic, callback, qos, raw=raw, event_callbacks=cb,
                                            qos_overriding_options=QoSOverridingOptions(Q.OVERRIDABLE))
        except Exception as exc:  # noqa: BLE001 - a bad qos_overrides.* value
            raise ConfigError(f"QoS override for {topic}: {exc}") from None

    def _incompatible(self, topic, kind, info):
        self.n["qos_incompatible"] += 1
        try:
            policy = qos_policy_name_from_kind(info.last_policy_kind)
        except Exception:  # noqa: BLE001 - an unknown kind still gets reported
            policy = str(info.last_policy_kind)
        name = self.resolve_topic_name(topic)
        if kind == "subscription":
            ent = self.state_sub if topic == STATE_TOPIC else self.path_sub
            text = (f"incompatible QoS on {name}: a publisher cannot match this subscription "
                    f"{self._qos_text(ent)}, policy {policy} (total {info.total_count}); change the publisher or "
                    f"set qos_overrides.{name}.subscription.<policy>")
        else:
            text = (f"incompatible QoS on {name}: a subscriber requests more than this publisher offers "
                    f"(reliable, volatile), policy {policy} (total {info.total_count})")
        self.event(ERROR, f"qos:{topic}:{kind}", text)

    # -------------------------------------------------------------- parameters
    def _validate_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name == "use_sim_time" and self.mode == LOCKSTEP and p.value is not True:
                reason = ("use_sim_time must stay true in lockstep mode (the steps follow the plant's /clock); "
                          "restart with mode:=realtime for the wall clock")
                self.get_logger().warning(f"refused use_sim_time = {p.value!r}: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        try:
            weights_from_parameters(params, self.weights)
        except ConfigError as exc:
            self.get_logger().warning(f"refused weights: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params) -> None:
        for p in params:
            if p.name in self.p:
                self.p[p.name] = p.value
                if p.name == "safe_decel":
                    self.core.safe_decel = float(p.value)
            elif p.name == "use_sim_time":
                self.sim_time = bool(p.value)
                if self.sim_time and hasattr(self, "clock_seen"):
                    self.watch_clock()
        w = weights_from_parameters(params, self.weights)
        if w is not None:
            self.core.set_weights(w)
            self.weights = w
            self.n["weight_changes"] += 1
            self.get_logger().info(f"weights changed: q_diag = {list(w.q)}, r_diag = {list(w.r)}")

    # -------------------------------------------------------------- status and logging
    def _log(self, level, key, text, period=1.0):
        """Log at the condition's level, at most once per ``period`` wall seconds per kind."""
        now = time.monotonic()
        key = f"{key}:{level}"
        if now - self.log_last.get(key, -math.inf) < period:
            return
        self.log_last[key] = now
        # one call site per severity: rclpy refuses a call site that changes its severity
        if level >= ERROR:
            self.get_logger().error(text)
        elif level == WARN:
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def event(self, level, key, message, log=True):
        """A condition: becomes the current status; logged (WARN/ERROR, throttled per kind)."""
        if log and level != OK:
            self._log(level, key, message)
        if level == WARN:
            self.last_warn = message
        elif level >= ERROR:
            self.last_error = message
        self.level, self.message = level, message
        # the next status reports the worst condition since the last one (latest among equals),
        # so an ERROR between two statuses is never replaced by a later WARN or OK
        if self.report is None or level >= self.report[0]:
            self.report = (level, message)
        if level != self.published_level:
            self.publish_status(immediate=True)

    def _status_values(self) -> dict:
        vals = {"mode": self.mode, "formulation": self.cfg.formulation,
                "waiting_for": self.wait_reason or "", "last_warn": self.last_warn, "last_error": self.last_error,
                "latency_ms": self.latency_ms,
                "latency_max_ms": self.latency_max_ms, "step_ms_max": self.step_ms_max,
                "solve_ms_mean": self.solve_ms_sum / max(1, self.n["steps"])}
        vals.update({k: self.n[k] for k in ("steps", "ok", "warn", "error", "safe", "fallback", "qp_failures",
                                            "deadline_misses", "out_of_order", "future_states", "duplicates",
                                            "superseded", "resent", "wait_timeouts", "bad_paths", "frame_errors",
                                            "internal_errors", "qos_incompatible")})
        return vals

    def publish_status(self, immediate=False):
        wall = time.monotonic()
        if immediate and wall - self.last_status_wall < 0.05:  # bounded: at most 20 level changes / s
            self.status_dirty = True
            return
        now_ns = self.get_clock().now().nanoseconds
        level, message = self.report if self.report is not None else (self.level, self.message)
        self.diag_pub.publish(C.diagnostic_array(now_ns, self.status_name, level, message,
                                                 self._status_values()))
        self.n["status_published"] += 1
        self.published_level = level
        self.report = None
        self.last_status_node_ns, self.last_status_wall = now_ns, wall
        self.status_dirty = False

    def maybe_publish_status(self):
        """Periodic status: every ``diagnostic_period`` of node clock, or of wall time while the
        node clock stands still (lock-step waits); a deferred level change at once."""
        period = self.p["diagnostic_period"]
        now_ns = self.get_clock().now().nanoseconds
        if self.status_dirty or self.last_status_node_ns is None or \
                now_ns - self.last_status_node_ns >= period * NS_PER_S or \
                (now_ns <= self.last_status_node_ns and time.monotonic() - self.last_status_wall >= period) or \
                now_ns < self.last_status_node_ns:
            self.publish_status()

    # -------------------------------------------------------------- inputs
    def clock_ready(self, now_ns=None) -> bool:
        """The node clock can judge stamps: wall time, or simulated time once a /clock arrived."""
        return not self.sim_time or self.clock_seen

    def watch_clock(self):
        """Under use_sim_time: notice the first /clock message (a raw subscription, dropped after
        it: rclpy's TimeSource does not say whether it has received one; time 0 is a valid time)."""
        if self.clock_sub is None and not self.clock_seen:
            from rosgraph_msgs.msg import Clock as ClockMsg
            self.clock_sub = self.create_subscription(
                ClockMsg, "/clock", self.on_first_clock,
                Q.requested(T.CLOCK), raw=True)

    def release_held(self):
        """The clock is there: judge the held states in the order they came."""
        held, self.held = self.held, []
        for s in held:
            self.consider_state(s)

    def on_first_clock(self, raw):
        if self.clock_seen:
            return
        self.clock_seen = True
        try:  # the TimeSource may take the same message after this callback: judge by it meanwhile
            from rclpy.serialization import deserialize_message
            from rosgraph_msgs.msg import Clock as ClockMsg
            self.clock_floor_ns = C.stamp_ns(deserialize_message(raw, ClockMsg).clock)
        except Exception:  # noqa: BLE001 - the floor is only an aid
            pass
        try:
            self.release_held()
        except Exception as exc:  # noqa: BLE001
            self.internal_error("clock callback", exc)

    def on_state(self, msg):
        t_recv = time.perf_counter()
        try:
            t_ns, x = C.state_from_msg(msg)
            self.n["states"] += 1
            if self.first_state_wall is None:
                self.first_state_wall = t_recv
            self.consider_state(StateIn(t_ns, x, msg.header.frame_id, t_recv, t_recv))
        except Exception as exc:  # noqa: BLE001 - the node stays up
            self.internal_error("state callback", exc)

    def consider_state(self, s: StateIn):
        """The ordering and future-stamp rules (docs/controller_node.md)."""
        t_ns = s.t_ns
        if self.mode == LOCKSTEP and self.last_cmd is not None and t_ns == self.last_used:
            self.n["resent"] += 1
            self.cmd_pub.publish(self.last_cmd)  # the plant re-sent: same answer
            return
        if self.latest_stamp is not None and t_ns < self.latest_stamp:
            self.n["out_of_order"] += 1
            self.event(WARN, "out_of_order", f"state stamped {_fmt_s(t_ns)} is older than the latest "
                       f"{_fmt_s(self.latest_stamp)}: dropped (out of order)")
            return
        if self.latest_stamp is not None and t_ns == self.latest_stamp:
            if self.queue and self.queue[-1].t_ns == t_ns:  # re-sent while it waits
                self.queue[-1].t_recv = s.t_recv
                self.try_lockstep()
            else:
                self.n["duplicates"] += 1
            return
        now_ns = max(self.get_clock().now().nanoseconds, self.clock_floor_ns if self.sim_time else 0)
        if not self.clock_ready():
            same = next((h for h in self.held if h.t_ns == t_ns), None)
            if same is not None:  # re-sent: keep its first receive time
                same.x, same.t_recv = s.x, s.t_recv
            else:
                self.held.append(s)
                if len(self.held) > HELD_MAX:
                    dropped = self.held.pop(0)
                    self.n["superseded"] += 1
                    self.event(WARN, "held", f"state stamped {_fmt_s(dropped.t_ns)} dropped: more than {HELD_MAX} "
                               "states arrived before the first /clock")
            self.set_waiting(f"/clock (use_sim_time is true and no clock has arrived; state stamped {_fmt_s(t_ns)} "
                             "held)", s.t_first)
            return
        tol_ns = self.future_tolerance_ns()
        if t_ns - now_ns > tol_ns:
            self.n["future_states"] += 1
            self.event(WARN, "future", f"state stamped {_fmt_s(t_ns)} is {(t_ns - now_ns) / NS_PER_S:.3f} s ahead of "
                       f"the node clock ({_fmt_s(now_ns)}; future_tolerance {tol_ns / NS_PER_S:g} s): refused")
            return
        self.latest_stamp = t_ns
        if self.mode == REALTIME:
            self.latest = s
            return
        self.queue.append(s)  # answered in order (a player's states may overtake its paths)
        if len(self.queue) > HELD_MAX:
            old = self.queue.pop(0)
            self.n["superseded"] += 1
            self.event(WARN, "superseded", f"state stamped {_fmt_s(old.t_ns)} got no command: more than "
                       f"{HELD_MAX} states waited for a reference")
        self.try_lockstep()

    def future_tolerance_ns(self) -> int:
        tol = self.p["future_tolerance"]
        if self.mode == LOCKSTEP:  # the plant publishes a state just before its /clock
            tol = max(tol, 2 * self.ts_ns / NS_PER_S)
        return int(round(tol * NS_PER_S))

    def on_path(self, raw: bytes):
        if raw == self.last_raw_path:  # the same message through the late-joiner subscription
            self.n["duplicate_paths"] += 1
            return
        self.last_raw_path = raw
        try:
            self.faults.maybe_raise("path")
            wp = C.decode_path(raw)
            frame = C.path_frame(raw)
        except C.ConversionError as exc:
            self.n["bad_paths"] += 1
            self.event(ERROR, "bad_path", f"ignored reference path: {exc}")
            return
        except Exception as exc:  # noqa: BLE001 - a decoder bug must not kill the node
            self.n["bad_paths"] += 1
            self.internal_error("path decoding", exc)
            return
        self.n["paths"] += 1
        self.waypoints, self.path_frame_id = wp, frame
        if self.mode == LOCKSTEP:
            self.recent_paths.append((wp, frame))
        if self.mode == LOCKSTEP and self.queue:
            self.try_lockstep()

    def internal_error(self, where, exc):
        self.n["internal_errors"] += 1
        self._log(ERROR, f"internal:{where}", f"internal error in {where}: {type(exc).__name__}: {exc}\n"
                  + traceback.format_exc())
        self.event(ERROR, f"internal_event:{where}", f"internal error in {where}: {type(exc).__name__}: {exc}",
                   log=False)

    # -------------------------------------------------------------- waiting before the first command
    def set_waiting(self, reason: str, since: float | None, level: int = WARN):
        """No command yet: remember what is missing (``level``: ERROR for input that is there but
        wrong, e.g. a frame mismatch); on_wall_tick reports it about once a second."""
        if self.last_cmd is not None:
            return
        self.wait_reason, self.wait_since, self.wait_level = reason, since, level
        level, text = self.waiting_status()
        if level != self.level:
            self.event(level, "waiting", text)

    def waiting_status(self):
        bound = self.p["lockstep_wait"] if self.mode == LOCKSTEP else self.p["start_timeout"]
        since = self.wait_since
        waited = time.perf_counter() - since if since is not None else 0.0
        text = f"no command yet: waiting for {self.wait_reason}"
        if since is not None and waited > bound:
            return ERROR, f"{text}, for {waited:.1f} s since the state's first receive (bound {bound:g} s)"
        return max(WARN, self.wait_level), text

    def missing_inputs(self) -> str | None:
        parts = []
        if self.first_state_wall is None:
            parts.append(f"a state on {self.state_topic}")
        elif self.latest_stamp is None and not self.held:
            parts.append(f"a state on {self.state_topic} that is neither out of order nor ahead of the node "
                         f"clock ({self.n['states']} received, all refused: see last_warn)")
        if self.waypoints is None:
            parts.append(f"a reference on {self.path_topic}")
        return " and ".join(parts) or None

    # -------------------------------------------------------------- lockstep
    def covers(self, wp, t_ns) -> bool:
        if wp is None or len(wp) < 2:
            return False
        if wp.t_ns[0] == wp.t_ns[-1]:  # untimed (all stamps equal): no time window to wait for
            return True
        return int(wp.t_ns[0]) <= t_ns and int(wp.t_ns[-1]) >= t_ns + self.cover_ns

    @property
    def pending(self) -> StateIn | None:
        """The oldest state waiting for its command (lock-step)."""
        return self.queue[0] if self.queue else None

    def try_lockstep(self):
        while self.queue:
            if not self._try_head():
                return

    def _try_head(self) -> bool:
        p = self.queue[0]
        # the newest path covering this state's horizon (a lagging node may have newer paths that
        # start after it: windows of one reference agree where they overlap, so any covering one
        # gives the same horizon reference)
        path = next(((wp, fr) for wp, fr in reversed(self.recent_paths) if self.covers(wp, p.t_ns)), None)
        if path is None:
            self.n["waits"] += 1
            if self.waypoints is None:
                what = f"a reference on {self.path_topic}"
            else:
                wp = self.waypoints
                span = f"[{_fmt_s(wp.t_ns[0])}, {_fmt_s(wp.t_ns[-1])}]" if len(wp) else "no poses"
                what = (f"a reference covering [{_fmt_s(p.t_ns)}, {_fmt_s(p.t_ns + self.cover_ns)}] for the state "
                        f"stamped {_fmt_s(p.t_ns)} (latest path: {span})")
            self.set_waiting(what, p.t_first)
            return False
        if not self.step(p, path=path):
            return False  # not usable yet (no command before the first usable input): it waits on
        self.queue.pop(0)
        return True

    def on_wall_tick(self):
        """Steady 10 Hz: /clock arrival, lock-step wait bounds, start-up reports, periodic status."""
        try:
            if self.late_path_sub is not None and self.n["paths"] > 0:
                self.destroy_subscription(self.late_path_sub)
                self.late_path_sub = None
            if self.clock_seen and self.clock_sub is not None:
                self.destroy_subscription(self.clock_sub)
                self.clock_sub = None
            if self.held and self.clock_ready():
                self.release_held()
            while self.queue and self.last_cmd is not None and \
                    time.perf_counter() - self.queue[0].t_first > self.p["lockstep_wait"]:
                p = self.queue.pop(0)
                self.n["wait_timeouts"] += 1
                self.step(p, forced=f"no reference covering the horizon of the state stamped {_fmt_s(p.t_ns)} "
                          f"within lockstep_wait = {self.p['lockstep_wait']:g} s of its first receive: safe command")
                self.try_lockstep()
            if self.last_cmd is None:
                missing = self.missing_inputs()
                if missing is not None and not self.held:
                    p = self.pending
                    self.wait_reason, self.wait_level = missing, WARN
                    self.wait_since = p.t_first if p is not None else self.first_state_wall
                if self.wait_reason is not None:
                    level, text = self.waiting_status()
                    self.event(level, "waiting", text)
            self.maybe_publish_status()
        except Exception as exc:  # noqa: BLE001
            self.internal_error("wall timer", exc)

    # -------------------------------------------------------------- realtime
    def on_tick(self):
        try:
            self._tick()
        except Exception as exc:  # noqa: BLE001
            self.internal_error("control timer", exc)

    def _tick(self):
        now = time.perf_counter()
        period = self.ts_ns / NS_PER_S
        if self.tick0 is None:
            self.tick0 = now
            self.tick_n = 0
        else:
            self.tick_n += 1
            # ticks that never ran (the previous step overran by more than a period)
            while now > self.tick0 + (self.tick_n + 1) * period:
                self.tick_n += 1
                self.n["deadline_misses"] += 1
        s = self.latest
        if s is None or (self.waypoints is None and self.last_cmd is None):
            return  # on_wall_tick names what is missing
        if s.t_ns == self.last_used:  # no new state since the last step: the core predicts it to now
            self.n["no_new_state"] += 1
        self.step(s, deadline=self.tick0 + (self.tick_n + 1) * period)

    # -------------------------------------------------------------- the step
    def frame_problem(self, state_frame: str) -> str | None:
        wp, pf = self.step_path
        if pf is None or wp is None:
            return None
        if self.expect_path_frame and pf != self.expect_path_frame:
            return f"reference path is in frame '{pf}', but path_frame requires '{self.expect_path_frame}'"
        want = self.expect_state_frame or pf
        if state_frame != want:
            src = "state_frame requires" if self.expect_state_frame else "the reference path is in"
            return (f"state is in frame '{state_frame}' but {src} '{want}' (frame mismatch; no tf2 here: "
                    "publish both in one frame or set path_frame/state_frame)")
        return None

    def _compute(self, s: StateIn, now_ns: int, forced: str | None) -> Command:
        self.faults.maybe_raise("step")
        if forced:
            return self.core.safe_command(forced)
        problem = self.frame_problem(s.frame)
        if problem:
            self.n["frame_errors"] += 1
            return self.core.safe_command(problem)
        # staleness is a real-time notion: in lock-step every state is answered as of its own stamp
        # (a plant waits for it; a player's clock may run ahead of a node that queues its states)
        timeout = self.p["state_timeout"]
        age = (now_ns - s.t_ns) / NS_PER_S
        if self.mode == REALTIME and age > timeout:
            return self.core.safe_command(f"state is {age:.3f} s old (stamp {_fmt_s(s.t_ns)}, timeout {timeout:g} s)")
        # real time: a state older than this tick (odometry slower than the control rate, latency)
        # is predicted to the tick with the commands already sent (ControllerCore.compute)
        cmd = self.core.compute(s.t_ns, s.x, self.step_path[0], now_ns=now_ns if self.mode == REALTIME else None)
        u = np.asarray(cmd.u, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):  # never a NaN on the wire
            cmd = self.core.safe_command(f"controller produced a non-finite command {u}")
        return cmd

    def _emergency(self, reason: str) -> Command:
        """The safe command when even the core's safe_command failed: previous steering, the
        acceleration one rate step toward safe_decel (from the last command sent)."""
        c = self.cfg.constraints
        delta, a = (list(self.last_cmd.position) if self.last_cmd is not None else [0.0, 0.0])[:2]
        delta = float(np.clip(delta if math.isfinite(delta) else 0.0, -c.delta_max, c.delta_max))
        a = a if math.isfinite(a) else 0.0
        a = a + float(np.clip(self.p["safe_decel"] - a, -c.daccel_max, c.daccel_max))
        return Command(u=np.array([delta, a]), level=ERROR, message=reason, safe=True)

    def step(self, s: StateIn, deadline=None, forced: str | None = None, path=None) -> bool:
        """Compute and publish the command for ``s``. Before the first command, a result that is
        the safe command is not published (the core is left as it was) and False returned."""
        t_start = time.perf_counter()
        now_ns = self.get_clock().now().nanoseconds
        started = self.last_cmd is not None
        self.step_path = path if path is not None else (self.waypoints, self.path_frame_id)
        snapshot = None if started else (self.core.u_prev.copy(), self.core.safe_count,
                                         list(self.core.delay.sent), self.core.last_step_ns)
        try:
            cmd = self._compute(s, now_ns, forced)
        except Exception as exc:  # noqa: BLE001 - any failure of a step: the safe command
            self.n["internal_errors"] += 1
            reason = f"internal error in the control step: {type(exc).__name__}: {exc}: safe command"
            self._log(ERROR, "internal:step", reason + "\n" + traceback.format_exc())
            try:
                cmd = self.core.safe_command(reason)
            except Exception:  # noqa: BLE001
                cmd = self._emergency(reason)
        if not started and cmd.safe:
            self.core.u_prev, self.core.safe_count, sent, self.core.last_step_ns = snapshot
            self.core.delay.sent.clear()
            self.core.delay.sent.extend(sent)
            self.set_waiting(f"a usable state and reference ({cmd.message})",
                             s.t_first if self.mode == LOCKSTEP else self.first_state_wall, cmd.level)
            return False
        msg = self.cmd_pub.make(s.t_ns, cmd.u, cmd.result, s.x, s.t_ns if self.mode == LOCKSTEP else now_ns,
                                self.ts_ns / NS_PER_S)
        self.cmd_pub.publish(msg)
        t_end = time.perf_counter()
        pub_ns = self.get_clock().now().nanoseconds
        if not started:
            self.wait_reason = None
            self.get_logger().info(f"first command, for the state stamped {_fmt_s(s.t_ns)}")
        self.last_cmd, self.last_used = msg, s.t_ns
        try:
            self._after_step(s, cmd, t_start, t_end, pub_ns, now_ns, deadline)
        except Exception as exc:  # noqa: BLE001 - reporting must not kill the node either
            self.internal_error("step reporting", exc)
        return True

    def _after_step(self, s, cmd, t_start, t_end, pub_ns, now_ns, deadline):
        res = cmd.result
        # the predicted path is built only when someone listens (the recorder does, RViz would)
        if res is not None and self.p["publish_prediction"] and self.pred_pub.get_subscription_count() > 0:
            tp = s.t_ns + np.arange(res.x_pred.shape[0], dtype=np.int64) * self.ts_ns
            frame = self.frame_id or self.step_path[1] or C.MAP_FRAME
            self.pred_pub.publish(C.encode_path(tp, res.x_pred[:, 4], res.x_pred[:, 5], res.x_pred[:, 2],
                                                frame, header_ns=s.t_ns))
        n = self.n
        n["steps"] += 1
        n[{OK: "ok", WARN: "warn"}.get(cmd.level, "error")] += 1
        if cmd.safe:
            n["safe"] += 1
        if res is not None and not res.solved:
            n["fallback"] += 1
        n["qp_failures"] = self.core.mpc.qp_failures  # the MPC's running count
        node_ms = (t_end - t_start) * 1e3
        missed = deadline is not None and t_end > deadline
        if missed:
            n["deadline_misses"] += 1
        receive_ms = (t_end - s.t_first) * 1e3
        # latency: lockstep = wall time from the state's first receive to its command's publication;
        # realtime = node clock at publication minus the state's stamp (includes transport and age)
        latency_ms = receive_ms if self.mode == LOCKSTEP else (pub_ns - s.t_ns) / 1e6
        self.latency_ms = latency_ms
        if not cmd.safe:  # a stale or unusable state is reported as such, not as latency
            self.latency_max_ms = max(self.latency_max_ms, latency_ms)
        self.step_ms_max = max(self.step_ms_max, node_ms)
        if res is not None:
            self.solve_ms_sum += res.qp_solve_s * 1e3
        values = {
            "stamp_s": s.t_ns / NS_PER_S, "state_stamp_ns": int(s.t_ns), "mode": self.mode,
            "formulation": self.cfg.formulation, "level": LEVEL_NAMES.get(cmd.level, "ERROR"),
            "solve_ms": res.qp_solve_s * 1e3 if res else 0.0,
            "mpc_step_ms": res.step_s * 1e3 if res else 0.0,
            "step_ms": node_ms, "step_ms_max": self.step_ms_max,
            "qp_iterations": res.qp_iterations if res else 0,
            "qp_status": res.status if res else "none",
            "qp_class": res.status_class if res else ("refused" if cmd.safe else "none"),
        }
        if res is not None:
            values.update({f"active_{k}": val for k, val in res.active.items()})
        values.update({
            "safe_count": n["safe"], "fallback_count": n["fallback"], "qp_failures": n["qp_failures"],
            "deadline_misses": n["deadline_misses"], "deadline_missed": missed,
            "latency_ms": latency_ms, "latency_max_ms": self.latency_max_ms,
            "receive_to_command_ms": receive_ms,
            "steps": n["steps"], "warn_count": n["warn"], "error_count": n["error"],
            "internal_errors": n["internal_errors"], "out_of_order": n["out_of_order"],
            "future_states": n["future_states"],
        })
        values.update({f"count_{k}": val for k, val in (cmd.counts or {}).items()})  # solved, inaccurate, ...
        self.debug_pub.publish(C.diagnostic_array(pub_ns, f"{self.status_name} step", cmd.level, cmd.message,
                                                  values))
        self.event(cmd.level, f"step:{cmd.level}", f"t = {_fmt_s(s.t_ns)}: {cmd.message}" if cmd.level != OK else "ok")
        self.maybe_publish_status()

    # -------------------------------------------------------------- shutdown
    def summary(self) -> dict:
        out = dict(self.n)
        out.update({"latency_max_ms": self.latency_max_ms, "step_ms_max": self.step_ms_max,
                    "solve_ms_mean": self.solve_ms_sum / max(1, self.n["steps"]),
                    "mode": self.mode, "formulation": self.cfg.formulation,
                    "q_diag": list(self.weights.q), "r_diag": list(self.weights.r)})
        return out

    def close(self):
        s = self.summary()
        self.get_logger().info(
            f"{s['steps']} steps: {s['ok']} ok, {s['warn']} warn, {s['error']} error, {s['safe']} safe, "
            f"{s['qp_failures']} QP failures, {s['deadline_misses']} deadline misses, "
            f"{s['out_of_order']} out of order, {s['future_states']} future, {s['internal_errors']} internal errors, "
            f"max step {s['step_ms_max']:.2f} ms")
        if self.summary_path:
            p = pathlib.Path(self.summary_path)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(s, indent=1))


def main(argv=None) -> int:
    return node_main(NODE_NAME, __doc__, specs(), ControllerNode, argv)


if __name__ == "__main__":
    sys.exit(main())
