"""The controller node's run counters and timing figures, as typed records.

:class:`Counters` has one field per counter: the node increments them, ``/diagnostics`` carries
those marked ``status`` (:meth:`Counters.status_values`, in field order), the summary JSON all of
them (:meth:`Counters.as_dict`), the shutdown log line a fixed selection (:meth:`Counters.line`).
:class:`Figures` holds the latency and step-time figures the same reports carry. No ROS imports.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from lpv_mpc_controller.core import OK, WARN


def _status(doc: str):
    """A counter that /diagnostics reports."""
    return field(default=0, metadata={"status": True, "doc": doc})


def _internal(doc: str):
    """A counter of the summary JSON only."""
    return field(default=0, metadata={"status": False, "doc": doc})


@dataclass
class Counters:
    steps: int = _status("steps answered with a command")
    ok: int = _status("steps at level OK")
    warn: int = _status("steps at level WARN")
    error: int = _status("steps at level ERROR")
    safe: int = _status("steps answered with the safe command")
    fallback: int = _status("steps whose QP did not solve (the shifted previous plan)")
    qp_failures: int = _status("the MPC's running count of failed QPs")
    deadline_misses: int = _status("realtime: due ticks passed without a tick, node clock (a step started "
                                   "more than a period late), from the first command on")
    out_of_order: int = _status("states older than the latest: dropped")
    future_states: int = _status("states too far ahead of the node clock: refused")
    duplicates: int = _status("states with the latest stamp again (realtime, or not waiting)")
    superseded: int = _status("states dropped from a full hold or lock-step queue")
    resent: int = _status("lock-step: re-sent states answered with the same command")
    wait_timeouts: int = _status("lock-step: states without a covering reference within lockstep_wait")
    bad_paths: int = _status("reference paths that could not be decoded")
    frame_errors: int = _status("steps refused for a frame mismatch")
    internal_errors: int = _status("exceptions caught in callbacks and steps")
    qos_incompatible: int = _status("incompatible-QoS events")
    waits: int = _internal("lock-step: times the queue's head waited for a covering reference")
    weight_changes: int = _internal("run-time changes of q_diag / r_diag")
    no_new_state: int = _internal("realtime: ticks without a new state since the previous step")
    states: int = _internal("states received")
    paths: int = _internal("reference paths accepted")
    status_published: int = _internal("/diagnostics statuses published")
    duplicate_paths: int = _internal("the same path again (the late-joiner subscription)")

    def count_level(self, level: int) -> None:
        """One more step at ``level`` (ok, warn, or error for anything else)."""
        if level == OK:
            self.ok += 1
        elif level == WARN:
            self.warn += 1
        else:
            self.error += 1

    def count_step(self, cmd, qp_failures: int) -> None:
        """A step answered with the Command ``cmd``; ``qp_failures``: the MPC's running count
        (deadline misses are the real-time policy's to count, per tick)."""
        self.steps += 1
        self.count_level(cmd.level)
        if cmd.safe:
            self.safe += 1
        if cmd.result is not None and not cmd.result.solved:
            self.fallback += 1
        self.qp_failures = qp_failures

    def status_values(self) -> dict:
        """The counters /diagnostics carries, by name."""
        return {f.name: getattr(self, f.name) for f in _STATUS_FIELDS}

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def line(self) -> str:
        """The counts of the shutdown log line."""
        return (f"{self.steps} steps: {self.ok} ok, {self.warn} warn, {self.error} error, {self.safe} safe, "
                f"{self.qp_failures} QP failures, {self.deadline_misses} deadline misses, "
                f"{self.out_of_order} out of order, {self.future_states} future, "
                f"{self.internal_errors} internal errors")


_STATUS_FIELDS = tuple(f for f in dataclasses.fields(Counters) if f.metadata["status"])


@dataclass
class Figures:
    """Latency [ms] of the latest step and its maximum over the steps that were not the safe
    command; the longest node step [ms]; the QP solve times' sum [ms]."""
    latency_ms: float = math.nan
    latency_max_ms: float = 0.0
    step_ms_max: float = 0.0
    solve_ms_sum: float = 0.0

    def record(self, latency_ms: float, step_ms: float, solve_ms: float | None, safe: bool) -> None:
        self.latency_ms = latency_ms
        if not safe:  # a stale or unusable state is reported as such, not as latency
            self.latency_max_ms = max(self.latency_max_ms, latency_ms)
        self.step_ms_max = max(self.step_ms_max, step_ms)
        if solve_ms is not None:
            self.solve_ms_sum += solve_ms

    def values(self, steps: int) -> dict:
        """latency_ms, latency_max_ms, step_ms_max and solve_ms_mean over ``steps`` steps."""
        return {"latency_ms": self.latency_ms, "latency_max_ms": self.latency_max_ms,
                "step_ms_max": self.step_ms_max, "solve_ms_mean": self.solve_ms_sum / max(1, steps)}


def summary(n: Counters, fig: Figures) -> dict:
    """The run's counters and figures, as the node's summary JSON has them."""
    f = fig.values(n.steps)
    return {**n.as_dict(), **{k: f[k] for k in ("latency_max_ms", "step_ms_max", "solve_ms_mean")}}
