"""The ``reference`` node: publishes a scenario as time-stamped nav_msgs/Path.

- ``reference/path``: a window of waypoints (each pose stamped with its planned time) from
  :func:`reference_publisher.sampling.sample_waypoints` with spacing ``spacing``, ``window``
  seconds long, starting at the waypoint at or before the node clock's now less ``history``
  (0.2 s: a state a little older than now is still covered on the wall clock); streamed at ``rate``
  Hz on the node clock. Reliable and transient local (depth 1), so a late controller still gets
  the latest window.
- ``reference/full_path``: the whole path [t0, t0 + t_end], latched (transient local), published
  once the run's time origin t0 is known (again if it changes).

**Time origin.** The scenario starts at t0, taken from ``vehicle/start`` (std_msgs/Header,
latched, published by the plant when it fixes the origin), unless ``start_time_ns`` is set
non-zero. Before t0 is known every window is anchored at the current time (origin = now, so the
first window is the scenario's start); after, at t0. Topic names are relative
(``--ros-args -r __ns:=/car1`` moves them).

Modes (parameter ``mode``): ``realtime`` (default, node clock) | ``lockstep`` (simulated time:
the node sets ``use_sim_time`` itself and follows the plant's /clock; before its first /clock it
publishes nothing).
"""
from __future__ import annotations

import sys

import numpy as np
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_policy_name_from_kind
from std_msgs.msg import Header

from av_foundation.ros import conv as C
from av_foundation.ros import qos as Q
from av_foundation.ros import topics as T
from av_foundation.ros.topics import START
from av_foundation.msg_math import NS_PER_S
from av_foundation.ros.params import FRAME_ID, LOCKSTEP, MODE, ConfigError, Spec, declare, node_main
from av_foundation.references import ReferenceError, make_reference

NODE_NAME = "reference"


def specs() -> list[Spec]:
    return [
        MODE,
        Spec("scenario", "u_shape", "ramp | parabola | u_shape | lane_change | a path CSV (t,X,Y or X,Y)",
             read_only=True),
        Spec("speed", 0.0, "path speed [m/s] for an untimed CSV path (0 = none)", 0.0, 200.0, True),
        Spec("spacing", 0.05, "time between waypoints [s]", 1e-3, 10.0, True),
        Spec("window", 4.0, "length of each streamed window [s]", 0.01, 1e4, True),
        Spec("history", 0.2, "each window starts this long before now [s] (so a slightly older state "
             "is still covered on the wall clock)", 0.0, 1e3, True),
        Spec("rate", 10.0, "windows per second of the node clock [Hz]", 0.01, 1000.0, True),
        Spec("start_time_ns", 0, "node-clock time [ns] of the scenario start; 0 = take it from vehicle/start "
             "(the plant's; before it arrives windows start at the current time)", read_only=True),
        FRAME_ID,
    ]


def window_times(now_ns: int, origin_ns: int, spacing_ns: int, count: int) -> np.ndarray:
    """Stamps of the window starting at the waypoint at or before ``now_ns`` (never before the start)."""
    i0 = max(0, (int(now_ns) - int(origin_ns)) // int(spacing_ns))
    return np.int64(origin_ns) + (i0 + np.arange(count, dtype=np.int64)) * np.int64(spacing_ns)


class ReferenceNode(Node):
    """The scenario's reference as time-stamped paths; see the module docstring."""

    def __init__(self, *, context=None, **kwargs):
        super().__init__(NODE_NAME, context=context, **kwargs)
        self.exit_code = None
        v = declare(self, specs())
        try:
            self.reference = make_reference(v["scenario"], speed=v["speed"] or None)
        except ReferenceError as exc:
            raise ConfigError(str(exc)) from None
        self.mode = v["mode"]
        if int(v["start_time_ns"]) < 0:
            raise ConfigError(f"start_time_ns must not be negative, got {v['start_time_ns']}")
        self.spacing_ns = int(round(v["spacing"] * NS_PER_S))
        self.count = int(round(v["window"] * NS_PER_S / self.spacing_ns)) + 1
        self.history_ns = int(round(v["history"] * NS_PER_S))
        if self.mode == LOCKSTEP and not self.get_parameter("use_sim_time").value:
            self.get_logger().info("lockstep: following the plant's /clock (use_sim_time set)")
            self.set_parameters([Parameter("use_sim_time", value=True)])
        self.sim = bool(self.get_parameter("use_sim_time").value)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.fixed_origin = int(v["start_time_ns"]) or None
        self.origin_ns = self.fixed_origin   # None until vehicle/start (or start_time_ns)
        self.frame_id = v["frame_id"] or C.MAP_FRAME
        self.published = 0
        self.last_pre_now = None
        qos_errors = dict(incompatible_qos=self._incompatible_qos)
        self.path_pub = self.create_publisher(Path, C.REFERENCE, Q.offered(T.REFERENCE),
                                              event_callbacks=PublisherEventCallbacks(**qos_errors))
        self.full_pub = self.create_publisher(Path, C.FULL_PATH, Q.offered(T.FULL_PATH),
                                              event_callbacks=PublisherEventCallbacks(**qos_errors))
        self.create_subscription(Header, START, self.on_start, Q.requested(T.START),
                                 event_callbacks=SubscriptionEventCallbacks(**qos_errors))
        self.n_full = int(self.reference.t_end * NS_PER_S // self.spacing_ns) + 1
        if self.origin_ns is not None:
            self.publish_full()
        self.publish_window()
        self.create_timer(1.0 / v["rate"], self.publish_window)  # the node clock (sim time in lockstep)
        if self.sim:
            # before the start the simulated clock stands still at t0: a wall-clock timer publishes the
            # window at t0 as soon as the first /clock arrives
            self.pre_timer = self.create_timer(1.0 / v["rate"], self.publish_pre_start,
                                               clock=Clock(clock_type=ClockType.STEADY_TIME))
        origin = (f"t0 = {self.origin_ns / NS_PER_S:.9f} s (start_time_ns)" if self.origin_ns is not None else
                  f"t0 from {self.resolve_topic_name(START)} (windows start at the current time until then)")
        self.get_logger().info(
            f"{self.reference.name}: {self.count} waypoints every {v['spacing']:g} s per window, "
            f"{v['rate']:g} Hz ({'simulated' if self.sim else 'wall'} clock), full path {self.n_full} poses; {origin}")

    # -------------------------------------------------------------- parameters, QoS events
    def _on_set_parameters(self, parameters):
        for p in parameters:
            if p.name == "use_sim_time" and bool(p.value) != self.sim:
                return SetParametersResult(
                    successful=False, reason=f"use_sim_time cannot change while the reference runs (mode "
                    f"{self.mode}" + (": it follows the plant's /clock" if self.mode == LOCKSTEP else "")
                    + "); restart the node to change it")
        return SetParametersResult(successful=True)

    def _incompatible_qos(self, event):
        self.get_logger().error(
            f"incompatible QoS with a peer ({qos_policy_name_from_kind(event.last_policy_kind)}, "
            f"{event.total_count} so far): see docs/running_nodes.md for each topic's QoS")

    # -------------------------------------------------------------- origin
    def on_start(self, msg: Header):
        t0 = C.stamp_ns(msg.stamp)
        if self.fixed_origin is not None:
            if t0 != self.fixed_origin:
                self.get_logger().warning(
                    f"{self.resolve_topic_name(START)} says t0 = {t0 / NS_PER_S:.9f} s; keeping start_time_ns = "
                    f"{self.fixed_origin / NS_PER_S:.9f} s", throttle_duration_sec=10.0)
            return
        if t0 == self.origin_ns:
            return
        if self.origin_ns is not None:
            self.get_logger().warning(f"a new run: t0 moves from {self.origin_ns / NS_PER_S:.9f} s to "
                                      f"{t0 / NS_PER_S:.9f} s")
        self.origin_ns = t0
        self.get_logger().info(f"t0 = {t0 / NS_PER_S:.9f} s from {self.resolve_topic_name(START)}")
        self.publish_full()
        self.publish_window()

    # -------------------------------------------------------------- publishing
    def path(self, t_ns, origin_ns: int) -> bytes:
        """Serialized nav_msgs/Path of the reference at the stamps t_ns (yaw: the tangent's)."""
        s = self.reference.sample((t_ns - origin_ns) / NS_PER_S)
        return C.encode_path(t_ns, s.x, s.y, s.psi, self.frame_id)

    def publish_full(self):
        full_t = window_times(self.origin_ns, self.origin_ns, self.spacing_ns, self.n_full)
        self.full_pub.publish(self.path(full_t, self.origin_ns))

    def publish_window(self):
        now = self.get_clock().now().nanoseconds
        origin = self.origin_ns
        if origin is None:
            if self.sim and now <= 0:
                return  # no /clock yet: there is no current time to anchor at
            origin = now
            self.last_pre_now = now
        t_ns = window_times(now - self.history_ns, origin, self.spacing_ns, self.count)
        self.path_pub.publish(self.path(t_ns, origin))
        self.published += 1

    def publish_pre_start(self):
        if self.origin_ns is not None:
            self.pre_timer.cancel()
            return
        if self.get_clock().now().nanoseconds != self.last_pre_now:
            self.publish_window()


def main(argv=None) -> int:
    return node_main(NODE_NAME, __doc__, specs(), lambda context, stop: ReferenceNode(context=context), argv)


if __name__ == "__main__":
    sys.exit(main())
