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
- ``realtime`` (:mod:`lpv_mpc_controller.realtime`): a timer at 1/Ts computes from the latest
  state and path; a tick that starts more than a period late on the node clock is a deadline
  miss; a state older than ``state_timeout`` gets the safe command.
- ``lockstep`` (:mod:`lpv_mpc_controller.lockstep`): one step per state (simulated time,
  ``use_sim_time`` set by the node): the command for the state stamped t_k is computed as soon as
  that state AND a reference window covering its horizon (:func:`lpv_mpc_controller.horizon.covers`)
  are there. A re-sent state (same stamp) gets the same command.

Start: no command until the first usable state and reference (WARN naming what is missing, about
once a second; ERROR after ``lockstep_wait`` / ``start_timeout`` wall seconds counted from the
FIRST receive of the state). After the first command, unusable input gives the safe command.
A state older than the latest one is dropped (WARN, counted); a state more than
``future_tolerance`` ahead of the node clock is refused alone (WARN, counted)
(:mod:`lpv_mpc_controller.inputs`). Any exception in a step gives the safe command, an ERROR and
an ``internal_errors`` count; the node stays up (:mod:`lpv_mpc_controller.control_step`).
This module converts messages, holds the parameters (:mod:`lpv_mpc_controller.node_params`) and
publishes what :mod:`lpv_mpc_controller.status` builds (counters: :mod:`lpv_mpc_controller.counters`).
"""
from __future__ import annotations

import json
import pathlib
import sys
import time
import traceback

import numpy as np
import rclpy.node
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, qos_policy_name_from_kind
from rclpy.qos_overriding_options import QoSOverridingOptions

from av_foundation.msg_math import NS_PER_S
from av_foundation.ros import conv as C
from av_foundation.ros import qos as Q
from av_foundation.ros import topics as T
from av_foundation.ros.commands import CommandPublisher
from av_foundation.ros.params import ConfigError, declare, node_main
from lpv_mpc_controller import node_params as NP
from lpv_mpc_controller.control_step import Stepper, warm_up
from lpv_mpc_controller.core import ERROR, OK, WARN, ControllerCore
from lpv_mpc_controller.counters import Counters, Figures, summary
from lpv_mpc_controller.faults import FaultInjector
from lpv_mpc_controller.inputs import Inputs, StateIn
from lpv_mpc_controller.lockstep import Lockstep
from lpv_mpc_controller.node_params import LOCKSTEP, REALTIME, specs
from lpv_mpc_controller.realtime import Realtime
from lpv_mpc_controller.status import STALL_MIN_S, STALL_PERIODS, Status, fmt_s, incompatible_qos_text, step_values

NODE_NAME = "controller"
COMPONENT = "mpc"                 # /diagnostics status: "<fully qualified node name>: mpc"
POLICIES = {REALTIME: Realtime, LOCKSTEP: Lockstep}


def _rel(name: str) -> str:
    """Relative topic name (so ``__ns`` namespaces it); same resolved name without a namespace."""
    return name.lstrip("/")


STATE_TOPIC, REFERENCE_TOPIC = _rel(T.STATE), _rel(T.REFERENCE)
COMMAND_TOPIC, PREDICTED_TOPIC, DEBUG_TOPIC = _rel(T.COMMAND), _rel(T.PREDICTED), _rel(T.DEBUG)
DIAGNOSTICS_TOPIC = "/diagnostics"  # absolute: the diagnostic aggregator listens there


class ControllerNode(rclpy.node.Node):
    """The controller node (ros2/examples style: built by :func:`main` through ``node_main``).
    ``faults``: a :class:`FaultInjector` for the tests of the exception handling (default: none)."""

    def __init__(self, context=None, stop=None, *, node_name: str = NODE_NAME, faults: FaultInjector | None = None,
                 **node_kwargs):
        super().__init__(node_name, context=context, **node_kwargs)
        self.exit_code = None
        self.stop = stop
        v = declare(self, specs())
        self.cfg = NP.config_from(v)
        self.mode = v["mode"]
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        if self.mode == LOCKSTEP and not self.sim_time:
            self.get_logger().info("lockstep runs on the plant's /clock: setting use_sim_time")
            self.set_parameters([Parameter("use_sim_time", value=True)])
            self.sim_time = True
        self.p = NP.RuntimeParams.from_values(v)
        warm_up(self.cfg)
        self.policy = POLICIES[self.mode](self)
        # the wall-clock time budget binds in real time only (lock-step stays deterministic)
        self.core = ControllerCore(self.cfg, safe_decel=v["safe_decel"], realtime=self.policy.realtime)
        self.weights = self.cfg.weights
        self.ts_ns = self.cfg.mpc.ts_ns
        self.summary_path = v["summary_json"]
        self.frame_id = v["frame_id"]
        self.faults = faults if faults is not None else FaultInjector()
        if self.faults:
            self.get_logger().warning(f"faults will be injected: {self.faults.spec}")
        self.counters, self.figures = Counters(), Figures()
        self.stepper = Stepper(self.core, self.policy, self.faults, self.counters, path_frame=v["path_frame"],
                               state_frame=v["state_frame"])
        self.status_name = f"{self.get_fully_qualified_name()}: {COMPONENT}"
        self.status = Status(self.get_logger(), stall_s=max(STALL_PERIODS * self.ts_ns / NS_PER_S, STALL_MIN_S))
        self.inputs = Inputs(self)
        self.step_path = None                 # the (waypoints, frame) the current step uses
        self.last_used = None                 # stamp of the latest state a command answered
        self.last_cmd = None                  # the latest command message sent
        # parameters: validated on set, applied after set (registered after the declarations)
        self.add_on_set_parameters_callback(lambda ps: NP.validate(ps, self.mode, self.weights, self.get_logger()))
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._make_topics(v["command_type"])
        if self.sim_time:
            self.inputs.watch_clock()
        self.policy.start()
        self.create_timer(0.1, self.on_wall_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        s = self.cfg.mpc
        self.get_logger().info(
            f"{self.cfg.formulation} ({self.mode}): Ts = {s.ts:g} s, Np = {s.horizon}, Nc = "
            f"{s.control_horizon}, q = {list(self.weights.q)}, r = {list(self.weights.r)}; "
            f"{self.state_topic} {self._qos_text(self.state_sub)}, {self.path_topic} {self._qos_text(self.path_sub)}")

    # -------------------------------------------------------------- topics
    def _make_topics(self, command_type: str) -> None:
        self.cmd_pub = CommandPublisher(self, command_type, COMMAND_TOPIC, None, C.BASE_FRAME,
                                        self.cfg.vehicle, create=self._publisher)
        self.pred_pub = self._publisher(Path, PREDICTED_TOPIC)
        self.debug_pub = self._publisher(DiagnosticArray, DEBUG_TOPIC)
        self.diag_pub = self._publisher(DiagnosticArray, DIAGNOSTICS_TOPIC)
        self.state_sub = self._subscription(Odometry, STATE_TOPIC, self.on_state, Q.requested(T.STATE))
        self.path_sub = self._subscription(Path, REFERENCE_TOPIC, self.inputs.on_path, Q.requested(T.REFERENCE),
                                           raw=True)
        self.state_topic, self.path_topic = self.state_sub.topic_name, self.path_sub.topic_name
        # A volatile subscription misses the path a transient-local publisher (the reference node,
        # a planner latching a static path) sent before it matched; in lock-step the reference
        # may not send another before the clock moves. Until the first path arrives, a second,
        # transient-local subscription fetches that latched path (it cannot match volatile
        # publishers: its incompatibility events are expected and not reported).
        self.late_path_sub = None
        if self.path_sub.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL:
            late = Q.requested(T.REFERENCE)
            late.durability = DurabilityPolicy.TRANSIENT_LOCAL
            self.late_path_sub = self.create_subscription(
                Path, REFERENCE_TOPIC, self.inputs.on_path, late, raw=True,
                event_callbacks=SubscriptionEventCallbacks(incompatible_qos=lambda _info: None))

    def _qos_text(self, ent) -> str:
        q = ent.qos_profile
        return f"({q.reliability.name.lower()}, {q.durability.name.lower()}, depth {q.depth})"

    def _publisher(self, msg_type, topic):
        cb = PublisherEventCallbacks(incompatible_qos=lambda info, t=topic: self._incompatible(t, "publisher", info))
        return self.create_publisher(msg_type, topic, Q.profile(T.RELIABLE), event_callbacks=cb)

    def _subscription(self, msg_type, topic, callback, qos, raw=False):
        cb = SubscriptionEventCallbacks(
            incompatible_qos=lambda info, t=topic: self._incompatible(t, "subscription", info))
        try:
            return self.create_subscription(msg_type, topic, callback, qos, raw=raw, event_callbacks=cb,
                                            qos_overriding_options=QoSOverridingOptions(Q.OVERRIDABLE))
        except Exception as exc:  # noqa: BLE001 - a bad qos_overrides.* value
            raise ConfigError(f"QoS override for {topic}: {exc}") from None

    def _incompatible(self, topic, kind, info):
        self.counters.qos_incompatible += 1
        try:
            policy = qos_policy_name_from_kind(info.last_policy_kind)
        except Exception:  # noqa: BLE001 - an unknown kind still gets reported
            policy = str(info.last_policy_kind)
        ent = self.state_sub if topic == STATE_TOPIC else self.path_sub
        text = incompatible_qos_text(self.resolve_topic_name(topic), kind, policy, info.total_count,
                                     self._qos_text(ent) if kind == "subscription" else None)
        self.event(ERROR, f"qos:{topic}:{kind}", text)

    # -------------------------------------------------------------- parameters
    def _apply_parameters(self, params) -> None:
        up = NP.apply(params, self.p, self.weights)
        if up.safe_decel is not None:
            self.core.safe_decel = up.safe_decel
        if up.sim_time is not None:
            self.sim_time = up.sim_time
            if self.sim_time:
                self.inputs.watch_clock()
        if up.weights is not None:
            self.core.set_weights(up.weights)
            self.weights = up.weights
            self.counters.weight_changes += 1
            self.get_logger().info(f"weights changed: q_diag = {list(up.weights.q)}, r_diag = {list(up.weights.r)}")

    # -------------------------------------------------------------- status
    def event(self, level, key, message, log=True):
        """A condition: becomes the current status; logged (WARN/ERROR, throttled per kind)."""
        if log and level != OK:
            self.status.log(level, key, message)
        if self.status.note(level, message):
            self.publish_status(immediate=True)

    def internal_error(self, where, exc):
        self.counters.internal_errors += 1
        self.status.log(ERROR, f"internal:{where}", f"internal error in {where}: {type(exc).__name__}: {exc}\n"
                        + traceback.format_exc())
        self.event(ERROR, f"internal_event:{where}", f"internal error in {where}: {type(exc).__name__}: {exc}",
                   log=False)

    def publish_status(self, immediate=False):
        wall = time.monotonic()
        if immediate and self.status.hold_back(wall):  # bounded: at most 20 level changes / s
            return
        now_ns = self.get_clock().now().nanoseconds
        level, message = self.status.take()
        values = {"mode": self.mode, "formulation": self.cfg.formulation, **self.status.values(),
                  **self.figures.values(self.counters.steps), **self.counters.status_values()}
        self.diag_pub.publish(C.diagnostic_array(now_ns, self.status_name, level, message, values))
        self.counters.status_published += 1
        self.status.published(level, now_ns, wall)

    def maybe_publish_status(self):
        if self.status.due(self.get_clock().now().nanoseconds, self.p.diagnostic_period):
            self.publish_status()

    def set_waiting(self, reason: str, since: float | None, level: int = WARN):
        """No command yet: remember what is missing (``level``: ERROR for input that is there but
        wrong, e.g. a frame mismatch); the wall tick reports it about once a second."""
        if self.last_cmd is not None:
            return
        self.status.wait(reason, since, level)
        level, text = self.status.waiting(self.policy.wait_bound())
        if level != self.status.level:
            self.event(level, "waiting", text)

    # -------------------------------------------------------------- callbacks
    def on_state(self, msg):
        t_recv = time.perf_counter()
        self.status.heard("state")
        try:
            t_ns, x = C.state_from_msg(msg)
            self.inputs.on_state(t_ns, x, msg.header.frame_id, t_recv)
        except Exception as exc:  # noqa: BLE001 - the node stays up
            self.internal_error("state callback", exc)

    def on_wall_tick(self):
        """Steady 10 Hz: /clock arrival, lock-step wait bounds, start-up reports, periodic status."""
        inputs = self.inputs
        try:
            if self.late_path_sub is not None and self.counters.paths > 0:
                self.destroy_subscription(self.late_path_sub)
                self.late_path_sub = None
            inputs.on_wall_tick()
            self.policy.on_wall_tick()
            if self.last_cmd is None:
                missing = inputs.missing(self.state_topic, self.path_topic)
                if missing is not None and not inputs.held:
                    p = self.policy.pending
                    self.status.wait(missing, p.t_first if p is not None else inputs.first_state_wall)
                if self.status.wait_reason is not None:
                    level, text = self.status.waiting(self.policy.wait_bound())
                    self.event(level, "waiting", text)
            self.maybe_publish_status()
        except Exception as exc:  # noqa: BLE001
            self.internal_error("wall timer", exc)

    # -------------------------------------------------------------- the step
    def step(self, s: StateIn, late: bool = False, forced: str | None = None, path=None) -> bool:
        """Compute and publish the command for ``s`` (``late``: its tick started more than a period
        late). Before the first command, a result that is the safe command is not published (the
        core is restored to its checkpoint) and False returned."""
        t_start = time.perf_counter()
        now_ns = self.get_clock().now().nanoseconds
        started = self.last_cmd is not None
        self.step_path = path if path is not None else (self.inputs.waypoints, self.inputs.path_frame_id)
        checkpoint = None if started else self.core.checkpoint()
        cmd = self.stepper.command(s, now_ns, self.step_path, forced, log=self.status.log, last_cmd=self.last_cmd,
                                   safe_decel=self.p.safe_decel)
        if not started and cmd.safe:
            self.core.restore(checkpoint)
            self.set_waiting(f"a usable state and reference ({cmd.message})",
                             self.policy.wait_since(s, self.inputs.first_state_wall), cmd.level)
            return False
        msg = self.cmd_pub.make(s.t_ns, cmd.u, cmd.result, s.x, self.policy.command_time(s, now_ns),
                                self.ts_ns / NS_PER_S)
        self.cmd_pub.publish(msg)
        t_end = time.perf_counter()
        pub_ns = self.get_clock().now().nanoseconds
        if not started:
            self.status.wait_reason = None
            self.get_logger().info(f"first command, for the state stamped {fmt_s(s.t_ns)}")
        self.last_cmd, self.last_used = msg, s.t_ns
        self.status.heard("command")
        try:
            self._after_step(s, cmd, t_end - t_start, t_end, pub_ns, late)
        except Exception as exc:  # noqa: BLE001 - reporting must not kill the node either
            self.internal_error("step reporting", exc)
        return True

    def _after_step(self, s, cmd, step_s, t_end, pub_ns, missed):
        res = cmd.result
        # the predicted path is built only when someone listens (the recorder does, RViz would)
        if res is not None and self.p.publish_prediction and self.pred_pub.get_subscription_count() > 0:
            tp = s.t_ns + np.arange(res.x_pred.shape[0], dtype=np.int64) * self.ts_ns
            frame = self.frame_id or self.step_path[1] or C.MAP_FRAME
            self.pred_pub.publish(C.encode_path(tp, res.x_pred[:, 4], res.x_pred[:, 5], res.x_pred[:, 2],
                                                frame, header_ns=s.t_ns))
        n = self.counters
        n.count_step(cmd, self.core.mpc.qp_failures)
        receive_ms = (t_end - s.t_first) * 1e3
        self.figures.record(self.policy.latency_ms(s, receive_ms, pub_ns), step_s * 1e3,
                            res.qp_solve_s * 1e3 if res is not None else None, cmd.safe)
        values = step_values(s.t_ns, self.mode, self.cfg.formulation, cmd, n, self.figures, step_ms=step_s * 1e3,
                             missed=missed, receive_ms=receive_ms)
        self.debug_pub.publish(C.diagnostic_array(pub_ns, f"{self.status_name} step", cmd.level, cmd.message,
                                                  values))
        self.event(cmd.level, f"step:{cmd.level}", f"t = {fmt_s(s.t_ns)}: {cmd.message}" if cmd.level != OK else "ok")
        self.maybe_publish_status()

    # -------------------------------------------------------------- shutdown
    def summary(self) -> dict:
        return {**summary(self.counters, self.figures), "mode": self.mode, "formulation": self.cfg.formulation,
                "time_budget_ms": self.core.mpc.budget_s * 1e3,
                "q_diag": list(self.weights.q), "r_diag": list(self.weights.r)}

    def close(self):
        self.get_logger().info(f"{self.counters.line()}, max step {self.figures.step_ms_max:.2f} ms")
        if self.summary_path:
            p = pathlib.Path(self.summary_path)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(self.summary(), indent=1))


def main(argv=None) -> int:
    return node_main(NODE_NAME, __doc__, specs(), ControllerNode, argv)


if __name__ == "__main__":
    sys.exit(main())
