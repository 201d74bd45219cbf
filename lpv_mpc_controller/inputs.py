"""The controller node's intake of states and reference paths (docs/controller_node.md,
"Ordering and future stamps"): decoded messages go through the ordering rule (a state older than
the latest is dropped, one equal to it is a re-send or a duplicate), the future-stamp rule and,
under use_sim_time, are held until the first /clock; an accepted state goes to the mode's
policy (:mod:`lpv_mpc_controller.lockstep`, :mod:`lpv_mpc_controller.realtime`).

:class:`Inputs` works for a host node that offers ``counters``, ``policy``, ``faults``,
``sim_time``, ``event``, ``set_waiting``, ``internal_error``, ``get_clock``,
``create_subscription`` and ``destroy_subscription``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from av_foundation.msg_math import NS_PER_S
from av_foundation.ros import conv as C
from av_foundation.ros import qos as Q
from av_foundation.ros import topics as T
from lpv_mpc_controller.core import ERROR, WARN
from lpv_mpc_controller.path_following import path_key
from lpv_mpc_controller.status import fmt_s

HELD_MAX = 1000  # states kept while waiting for the first /clock (and, lock-step, for a reference)


@dataclass
class StateIn:
    t_ns: int
    x: np.ndarray
    frame: str
    t_first: float     # perf_counter of the first receive of this stamp
    t_recv: float      # perf_counter of the latest receive


class Inputs:
    def __init__(self, host):
        self.host = host
        self.waypoints = None                 # the latest accepted reference path
        self.path_frame_id = None             # ... and its frame
        self.last_raw_path = None
        self.held: list[StateIn] = []         # states received before the first /clock, in order
        self.latest_stamp = None              # newest accepted state stamp (ordering rule)
        self.first_state_wall = None          # perf_counter of the first received state
        self.clock_seen, self.clock_sub, self.clock_floor_ns = False, None, 0

    # ------------------------------------------------------------ /clock
    def clock_ready(self) -> bool:
        """The node clock can judge stamps: wall time, or simulated time once a /clock arrived."""
        return not self.host.sim_time or self.clock_seen

    def watch_clock(self) -> None:
        """Under use_sim_time: notice the first /clock message (a raw subscription, dropped after
        it: rclpy's TimeSource does not say whether it has received one; time 0 is a valid time)."""
        if self.clock_sub is None and not self.clock_seen:
            from rosgraph_msgs.msg import Clock as ClockMsg
            self.clock_sub = self.host.create_subscription(ClockMsg, "/clock", self.on_first_clock,
                                                           Q.requested(T.CLOCK), raw=True)

    def on_first_clock(self, raw) -> None:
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
            self.host.internal_error("clock callback", exc)

    def on_wall_tick(self) -> None:
        """Drop the /clock subscription once a clock arrived; judge the held states."""
        if self.clock_seen and self.clock_sub is not None:
            self.host.destroy_subscription(self.clock_sub)
            self.clock_sub = None
        if self.held and self.clock_ready():
            self.release_held()

    def release_held(self) -> None:
        """The clock is there: judge the held states in the order they came."""
        held, self.held = self.held, []
        for s in held:
            self.consider(s)

    # ------------------------------------------------------------ states
    def on_state(self, t_ns: int, x, frame: str, t_recv: float) -> None:
        """A decoded state message received at ``t_recv`` (perf_counter)."""
        self.host.counters.states += 1
        if self.first_state_wall is None:
            self.first_state_wall = t_recv
        self.consider(StateIn(t_ns, x, frame, t_recv, t_recv))

    def consider(self, s: StateIn) -> None:
        """The ordering and future-stamp rules."""
        host, n, policy = self.host, self.host.counters, self.host.policy
        t_ns = s.t_ns
        if policy.resend(s):
            return
        if self.latest_stamp is not None and t_ns < self.latest_stamp:
            n.out_of_order += 1
            host.event(WARN, "out_of_order", f"state stamped {fmt_s(t_ns)} is older than the latest "
                       f"{fmt_s(self.latest_stamp)}: dropped (out of order)")
            return
        if self.latest_stamp is not None and t_ns == self.latest_stamp:
            policy.duplicate(s)
            return
        now_ns = max(host.get_clock().now().nanoseconds, self.clock_floor_ns if host.sim_time else 0)
        if not self.clock_ready():
            same = next((h for h in self.held if h.t_ns == t_ns), None)
            if same is not None:  # re-sent: keep its first receive time
                same.x, same.t_recv = s.x, s.t_recv
            else:
                self.held.append(s)
                if len(self.held) > HELD_MAX:
                    dropped = self.held.pop(0)
                    n.superseded += 1
                    host.event(WARN, "held", f"state stamped {fmt_s(dropped.t_ns)} dropped: more than {HELD_MAX} "
                               "states arrived before the first /clock")
            host.set_waiting(f"/clock (use_sim_time is true and no clock has arrived; state stamped {fmt_s(t_ns)} "
                             "held)", s.t_first)
            return
        tol_ns = self.future_tolerance_ns()
        if t_ns - now_ns > tol_ns:
            n.future_states += 1
            host.event(WARN, "future", f"state stamped {fmt_s(t_ns)} is {(t_ns - now_ns) / NS_PER_S:.3f} s ahead of "
                       f"the node clock ({fmt_s(now_ns)}; future_tolerance {tol_ns / NS_PER_S:g} s): refused")
            return
        self.latest_stamp = t_ns
        policy.accept(s)

    def future_tolerance_ns(self) -> int:
        return self.host.policy.future_tolerance_ns(self.host.p.future_tolerance)

    # ------------------------------------------------------------ paths
    def on_path(self, raw: bytes) -> None:
        """A serialized nav_msgs/Path (from either path subscription)."""
        host, n = self.host, self.host.counters
        if raw == self.last_raw_path:  # the same message through the late-joiner subscription
            n.duplicate_paths += 1
            return
        self.last_raw_path = raw
        try:
            host.faults.maybe_raise("path")
            wp = C.decode_path(raw)
            frame = C.path_frame(raw)
            path_key(wp, frame)  # the follower's identity of the path, computed here once per message
        except C.ConversionError as exc:
            n.bad_paths += 1
            host.event(ERROR, "bad_path", f"ignored reference path: {exc}")
            return
        except Exception as exc:  # noqa: BLE001 - a decoder bug must not kill the node
            n.bad_paths += 1
            host.internal_error("path decoding", exc)
            return
        n.paths += 1
        self.waypoints, self.path_frame_id = wp, frame
        host.policy.on_path(wp, frame)

    # ------------------------------------------------------------ what is missing
    def missing(self, state_topic: str, path_topic: str) -> str | None:
        """What the node still lacks to start (None: nothing)."""
        parts = []
        if self.first_state_wall is None:
            parts.append(f"a state on {state_topic}")
        elif self.latest_stamp is None and not self.held:
            parts.append(f"a state on {state_topic} that is neither out of order nor ahead of the node "
                         f"clock ({self.host.counters.states} received, all refused: see last_warn)")
        if self.waypoints is None:
            parts.append(f"a reference on {path_topic}")
        return " and ".join(parts) or None
