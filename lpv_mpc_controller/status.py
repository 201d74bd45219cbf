"""What the controller node reports, without the publishing: its condition (the status
``<node>: mpc`` on /diagnostics: level, message, when the next one is due), the start-up wait,
log throttling, and the per-step figures of ``controller/debug`` (docs/controller_node.md,
"Diagnostics"). No ROS imports: the node passes its logger and publishes what this builds.

The status is a heartbeat: it goes out at a fixed rate of the node clock (or of wall time while
the node clock stands still) whether or not a command can be computed, numbered (``heartbeat``),
and says what the node waits for: before the first command the missing input (:meth:`Status.wait`),
after it, when no command went out for ``stall_s`` wall seconds, WARN "alive, no command for X s:
waiting for a new state ..." (:meth:`Status.liveness`), so a supervisor tells a node that is alive
but starved of input from a dead one (no status at all).
"""
from __future__ import annotations

import math
import time

from av_foundation.msg_math import NS_PER_S
from lpv_mpc_controller.core import ERROR, OK, WARN

LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}
STALL_PERIODS, STALL_MIN_S = 5, 0.5  # no command for max(5 Ts, 0.5 s) wall: "alive, waiting for ..."
IMMEDIATE_GAP_S = 0.05  # level changes go out at once, at most one per this many wall seconds


def fmt_s(t_ns) -> str:
    return f"{t_ns / NS_PER_S:.3f} s"


class Status:
    """The node's condition. :meth:`note` records one (it becomes the current level and message;
    the next status carries the worst since the previous one, the latest among equals, so an
    ERROR between two statuses is never replaced by a later WARN or OK); :meth:`log` logs at a
    condition's level at most once per period per kind; :meth:`wait` / :meth:`waiting` hold why
    there is no command yet."""

    def __init__(self, logger, stall_s: float = math.inf):
        self.logger = logger
        self.stall_s = stall_s                 # no command for this many wall seconds: "alive, waiting"
        self.heard_wall: dict[str, float] = {}  # time.monotonic() of the latest "state" and "command"
        self.seq = 0                           # statuses published (the heartbeat's number)
        self.level, self.message = WARN, "starting: no state or reference yet"
        self.report = None                     # (level, message) the next status carries
        self.last_warn = self.last_error = ""  # the latest of each (a status shows only the current one)
        self.published_level = None
        self.last_node_ns = None               # node clock of the last published status
        self.last_wall = -math.inf             # time.monotonic() of the last published status
        self.dirty = False                     # a level change waits for the next check
        self.log_last: dict[str, float] = {}
        self.wait_reason = None                # why there is no command yet (None once started)
        self.wait_since = None                 # perf_counter the wait bound counts from
        self.wait_level = WARN

    # ------------------------------------------------------------ conditions and logging
    def log(self, level, key, text, period=1.0) -> None:
        """Log at the condition's level, at most once per ``period`` wall seconds per kind."""
        now = time.monotonic()
        key = f"{key}:{level}"
        if now - self.log_last.get(key, -math.inf) < period:
            return
        self.log_last[key] = now
        # one call site per severity: rclpy refuses a call site that changes its severity
        if level >= ERROR:
            self.logger.error(text)
        elif level == WARN:
            self.logger.warning(text)
        else:
            self.logger.info(text)

    def note(self, level, message) -> bool:
        """A condition becomes the current one; True when its level is not the published one
        (the node then publishes a status at once)."""
        if level == WARN:
            self.last_warn = message
        elif level >= ERROR:
            self.last_error = message
        self.level, self.message = level, message
        if self.report is None or level >= self.report[0]:
            self.report = (level, message)
        return level != self.published_level

    # ------------------------------------------------------------ publication schedule
    def hold_back(self, wall: float) -> bool:
        """An immediate status within IMMEDIATE_GAP_S of the previous one waits (dirty)."""
        if wall - self.last_wall < IMMEDIATE_GAP_S:
            self.dirty = True
            return True
        return False

    def due(self, now_ns: int, period: float) -> bool:
        """A periodic status is due: every ``period`` of node clock, or of wall time while the
        node clock stands still (lock-step waits), a deferred level change at once."""
        last = self.last_node_ns
        return (self.dirty or last is None or now_ns - last >= period * NS_PER_S or
                (now_ns <= last and time.monotonic() - self.last_wall >= period) or now_ns < last)

    def take(self):
        """(level, message) of the status to publish now: the liveness WARN in place of an OK."""
        out = self.report if self.report is not None else (self.level, self.message)
        alive = self.liveness()
        return alive if alive is not None and alive[0] > out[0] else out

    def heard(self, what: str) -> None:
        """A ``"state"`` arrived or a ``"command"`` went out (now, wall clock)."""
        self.heard_wall[what] = time.monotonic()

    def liveness(self, now: float | None = None):
        """After the first command: (WARN, "alive, no command for X s: waiting for ...") when no
        command went out for ``stall_s`` wall seconds, else None."""
        cmd = self.heard_wall.get("command")
        now = time.monotonic() if now is None else now
        if cmd is None or now - cmd < self.stall_s:
            return None
        st = self.heard_wall.get("state")
        if st is None or st <= cmd:
            what = ("a new state (none since the last command" if st is None else
                    f"a new state (the last arrived {now - st:.1f} s ago, before the last command") + \
                "): is the plant or state source running?"
        else:
            what = (f"a state it can answer (states arrive, the last {now - st:.1f} s ago, but none led to a "
                    "command: stale, out of order or waiting for /clock)")
        return WARN, f"alive, no command for {now - cmd:.1f} s: waiting for {what}"

    def published(self, level, now_ns: int, wall: float) -> None:
        self.seq += 1
        self.published_level = level
        self.report = None
        self.last_node_ns, self.last_wall = now_ns, wall
        self.dirty = False

    def values(self) -> dict:
        alive = self.liveness()
        waiting = self.wait_reason or (alive[1].split("waiting for ", 1)[1] if alive else "")
        return {"heartbeat": self.seq + 1, "waiting_for": waiting, "last_warn": self.last_warn, "last_error": self.last_error}

    # ------------------------------------------------------------ waiting before the first command
    def wait(self, reason: str, since: float | None, level: int = WARN) -> None:
        self.wait_reason, self.wait_since, self.wait_level = reason, since, level

    def waiting(self, bound: float):
        """(level, text) of the wait: ERROR once it lasted longer than ``bound`` wall seconds."""
        since = self.wait_since
        waited = time.perf_counter() - since if since is not None else 0.0
        text = f"no command yet: waiting for {self.wait_reason}"
        if since is not None and waited > bound:
            return ERROR, f"{text}, for {waited:.1f} s since the state's first receive (bound {bound:g} s)"
        return max(WARN, self.wait_level), text


def incompatible_qos_text(name: str, kind: str, policy: str, total: int, qos_text: str | None) -> str:
    """The ERROR of an incompatible-QoS event on the topic ``name``: ``kind`` "subscription"
    (``qos_text``: this subscription's QoS) or "publisher"."""
    if kind == "subscription":
        return (f"incompatible QoS on {name}: a publisher cannot match this subscription "
                f"{qos_text}, policy {policy} (total {total}); change the publisher or "
                f"set qos_overrides.{name}.subscription.<policy>")
    return (f"incompatible QoS on {name}: a subscriber requests more than this publisher offers "
            f"(reliable, volatile), policy {policy} (total {total})")


def step_values(t_ns: int, mode: str, formulation: str, cmd, n, fig, *, step_ms: float, missed: bool,
                receive_ms: float) -> dict:
    """The values of one step's ``controller/debug`` status: ``cmd`` the Command, ``n`` the
    Counters and ``fig`` the Figures after the step."""
    res = cmd.result
    values = {
        "stamp_s": t_ns / NS_PER_S, "state_stamp_ns": int(t_ns), "mode": mode,
        "formulation": formulation, "level": LEVEL_NAMES.get(cmd.level, "ERROR"),
        "solve_ms": res.qp_solve_s * 1e3 if res else 0.0,
        "mpc_step_ms": res.step_s * 1e3 if res else 0.0,
        "step_ms": step_ms, "step_ms_max": fig.step_ms_max,
        "qp_iterations": res.qp_iterations if res else 0,
        "qp_status": res.status if res else "none",
        "qp_class": res.status_class if res else ("refused" if cmd.safe else "none"),
    }
    if res is not None:
        values.update({f"active_{k}": val for k, val in res.active.items()})
    values.update({
        "safe_count": n.safe, "fallback_count": n.fallback, "qp_failures": n.qp_failures,
        "deadline_misses": n.deadline_misses, "deadline_missed": missed,
        "latency_ms": fig.latency_ms, "latency_max_ms": fig.latency_max_ms,
        "receive_to_command_ms": receive_ms,
        "steps": n.steps, "warn_count": n.warn, "error_count": n.error,
        "internal_errors": n.internal_errors, "out_of_order": n.out_of_order,
        "future_states": n.future_states,
    })
    values.update({f"count_{k}": val for k, val in (cmd.counts or {}).items()})  # solved, inaccurate, ...
    return values
