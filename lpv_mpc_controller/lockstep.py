"""Lock-step mode: one step per state, on simulated time (the node sets use_sim_time).

The command for the state stamped t is computed as soon as that state and a reference window
covering its horizon (:func:`lpv_mpc_controller.horizon.covers`) are there. States that wait are
queued and answered in order, each with the newest of the last PATHS_KEPT paths that covers it
(windows of one reference agree where they overlap, so any covering one gives the same horizon
reference). A re-sent state (the stamp already answered) gets the same command. A state whose
horizon no reference covers within ``lockstep_wait`` wall seconds of its first receive gets the
safe command (after the first command; before it, the wait becomes an ERROR).
"""
from __future__ import annotations

import collections
import time

from av_foundation.msg_math import NS_PER_S
from lpv_mpc_controller.core import WARN
from lpv_mpc_controller.horizon import covers, horizon_span_ns
from lpv_mpc_controller.inputs import HELD_MAX, StateIn
from lpv_mpc_controller.node_params import LOCKSTEP
from lpv_mpc_controller.policy import Policy
from lpv_mpc_controller.status import fmt_s

PATHS_KEPT = 64  # recent paths searched for one covering a queued state


class Lockstep(Policy):
    """The host also offers ``cmd_pub``, ``event``, ``set_waiting`` and ``path_topic``."""
    name = LOCKSTEP

    def __init__(self, host):
        super().__init__(host)
        self.settings = host.cfg.mpc
        self.queue: list[StateIn] = []  # states waiting for their command, oldest first
        self.recent_paths = collections.deque(maxlen=PATHS_KEPT)  # (waypoints, frame), newest last

    # ------------------------------------------------------------ intake
    def resend(self, s) -> bool:
        h = self.host
        if h.last_cmd is not None and s.t_ns == h.last_used:
            h.counters.resent += 1
            h.cmd_pub.publish(h.last_cmd)  # the plant re-sent: same answer
            return True
        return False

    def duplicate(self, s) -> None:
        if self.queue and self.queue[-1].t_ns == s.t_ns:  # re-sent while it waits
            self.queue[-1].t_recv = s.t_recv
            self.try_queue()
        else:
            self.host.counters.duplicates += 1

    def accept(self, s) -> None:
        self.queue.append(s)  # answered in order (a player's states may overtake its paths)
        if len(self.queue) > HELD_MAX:
            old = self.queue.pop(0)
            self.host.counters.superseded += 1
            self.host.event(WARN, "superseded", f"state stamped {fmt_s(old.t_ns)} got no command: more than "
                            f"{HELD_MAX} states waited for a reference")
        self.try_queue()

    def on_path(self, wp, frame: str) -> None:
        self.recent_paths.append((wp, frame))
        if self.queue:
            self.try_queue()

    def on_wall_tick(self) -> None:
        """The wait bound of the queue's head (after the first command: the safe command)."""
        h = self.host
        while self.queue and h.last_cmd is not None and \
                time.perf_counter() - self.queue[0].t_first > h.p.lockstep_wait:
            p = self.queue.pop(0)
            h.counters.wait_timeouts += 1
            h.step(p, forced=f"no reference covering the horizon of the state stamped {fmt_s(p.t_ns)} "
                   f"within lockstep_wait = {h.p.lockstep_wait:g} s of its first receive: safe command")
            self.try_queue()

    @property
    def pending(self) -> StateIn | None:
        return self.queue[0] if self.queue else None

    def future_tolerance_ns(self, tolerance_s: float) -> int:
        # the plant publishes a state just before its /clock
        return super().future_tolerance_ns(max(tolerance_s, 2 * self.ts_ns / NS_PER_S))

    # ------------------------------------------------------------ the queue
    def try_queue(self) -> None:
        while self.queue:
            if not self._try_head():
                return

    def _try_head(self) -> bool:
        h = self.host
        p = self.queue[0]
        # the newest path covering this state's horizon (a lagging node may have newer paths that
        # start after it)
        path = next(((wp, fr) for wp, fr in reversed(self.recent_paths) if covers(wp, p.t_ns, self.settings)),
                    None)
        if path is None:
            h.counters.waits += 1
            wp = h.inputs.waypoints
            if wp is None:
                what = f"a reference on {h.path_topic}"
            else:
                span = f"[{fmt_s(wp.t_ns[0])}, {fmt_s(wp.t_ns[-1])}]" if len(wp) else "no poses"
                what = (f"a reference covering [{fmt_s(p.t_ns)}, {fmt_s(p.t_ns + horizon_span_ns(self.settings))}] "
                        f"for the state stamped {fmt_s(p.t_ns)} (latest path: {span})")
            h.set_waiting(what, p.t_first)
            return False
        if not h.step(p, path=path):
            return False  # not usable yet (no command before the first usable input): it waits on
        self.queue.pop(0)
        return True

    # ------------------------------------------------------------ the wait and the step
    def wait_bound(self) -> float:
        return self.host.p.lockstep_wait

    def wait_since(self, s, first_state_wall):
        return s.t_first

    def command_time(self, s, now_ns: int) -> int:
        return s.t_ns

    def latency_ms(self, s, receive_ms: float, pub_ns: int) -> float:
        # wall time from the state's first receive to its command's publication
        return receive_ms
