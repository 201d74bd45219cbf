"""The interface of the controller node's two modes: when a step runs, what an accepted state
does, and the few rules that differ between them. :class:`lpv_mpc_controller.realtime.Realtime`
(a timer at 1/Ts on the node clock) and :class:`lpv_mpc_controller.lockstep.Lockstep` (one step
per state, on simulated time) implement it; the node and its intake call only these methods.

A policy works for a host node that offers ``step``, ``counters``, ``p`` (RuntimeParams),
``inputs``, ``last_cmd``, ``last_used`` and, per mode, what its module names.
"""
from __future__ import annotations

from av_foundation.msg_math import NS_PER_S


class Policy:
    name = ""
    realtime = False  # the core enforces its wall-clock time budget (real time only)

    def __init__(self, host):
        self.host = host
        self.ts_ns = host.cfg.mpc.ts_ns

    def start(self) -> None:
        """Create the mode's timers (called once, before the node's wall timer)."""

    # ------------------------------------------------------------ intake
    def resend(self, s) -> bool:
        """Whether ``s`` is a re-send that was answered here (before any other rule)."""
        return False

    def duplicate(self, s) -> None:
        """``s`` has the latest accepted stamp."""
        self.host.counters.duplicates += 1

    def accept(self, s) -> None:
        """``s`` passed the ordering and future-stamp rules."""
        raise NotImplementedError

    def on_path(self, wp, frame: str) -> None:
        """A new reference path was accepted."""

    def on_wall_tick(self) -> None:
        """The node's steady 10 Hz timer."""

    @property
    def pending(self):
        """The oldest state waiting for its command, if the mode queues states."""
        return None

    def future_tolerance_ns(self, tolerance_s: float) -> int:
        return int(round(tolerance_s * NS_PER_S))

    # ------------------------------------------------------------ the wait before the first command
    def wait_bound(self) -> float:
        """Wall seconds after which the start-up wait is an ERROR."""
        raise NotImplementedError

    def wait_since(self, s, first_state_wall):
        """What the start-up wait for ``s`` counts from (perf_counter)."""
        raise NotImplementedError

    # ------------------------------------------------------------ the step
    def core_now(self, now_ns: int):
        """The ``now_ns`` ControllerCore.compute gets (None: the state's stamp)."""
        return None

    def stale(self, s, now_ns: int) -> str | None:
        """Why ``s`` is too old to answer at ``now_ns`` (None: it is not)."""
        return None

    def command_time(self, s, now_ns: int) -> int:
        """The time the command for ``s`` is sent at (the command message's send stamp)."""
        raise NotImplementedError

    def latency_ms(self, s, receive_ms: float, pub_ns: int) -> float:
        raise NotImplementedError
