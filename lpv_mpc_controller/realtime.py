"""Real-time mode: a timer at 1/Ts (node clock) computes from the latest accepted state and path.

Everything measured against the period uses the node clock (wall time, or ``/clock`` under
use_sim_time), so simulated time at any real-time factor gives the counters real time would:

- deadline miss: the control timer's ticks are due at T_0 + k Ts on the node clock (T_0: the
  first tick after the first command). A tick that starts at node time ``now`` more than a period
  after it was due (the previous step overran, the executor or the clock source was late) is one
  miss for every due time it passed without a tick: ``steps + deadline_misses`` is the number of
  periods of node time since the first command. Before the first command nothing is counted; a
  clock that goes back (a simulator restarted) re-anchors the due times.
- staleness: after the first command a state older than ``state_timeout`` on the node clock gets
  the safe command; a state older than the tick is predicted to it by the core with the commands
  already sent (ControllerCore.compute's ``now_ns``).
- a new path's plan is made in a worker thread (PathFollower.plan_in_background): the steps keep
  the plan in use until it is ready, so a long re-plan does not delay the commands.
- the solver's time budget (``time_budget`` x Ts) is wall-clock time (what the CPU has): under
  use_sim_time it is scaled by the wall seconds a node-clock second lasts (1 / real-time factor,
  measured between ticks and smoothed, :class:`ClockRate`), never below the real-time budget.
"""
from __future__ import annotations

import time

from av_foundation.msg_math import NS_PER_S
from lpv_mpc_controller.node_params import REALTIME
from lpv_mpc_controller.policy import Policy
from lpv_mpc_controller.status import fmt_s

RATE_SMOOTHING = 0.2   # weight of the newest period in the smoothed wall / node-clock ratio
RATE_MAX = 20.0        # the budget grows at most this much (a paused /clock is not a slow one)


class ClockRate:
    """The smoothed ratio of wall time to node-clock time between ticks (1 / real-time factor)."""

    def __init__(self):
        self.ratio = 1.0
        self.prev = None  # (wall s, node ns) of the previous tick

    def tick(self, wall_s: float, node_ns: int) -> float:
        prev, self.prev = self.prev, (wall_s, node_ns)
        if prev is not None and node_ns > prev[1]:
            r = (wall_s - prev[0]) / ((node_ns - prev[1]) / NS_PER_S)
            self.ratio += RATE_SMOOTHING * (min(max(r, 0.0), RATE_MAX) - self.ratio)
        return self.ratio


def set_time_budget(mpc, budget_s: float) -> None:
    """Give the MPC's solver ``budget_s`` wall seconds per step from the next step on (the solver's
    time limit set through its adapter's setter, when it has one: OSQP's public API has none)."""
    mpc.budget_s = budget_s
    qp = getattr(mpc, "_qp", None)  # the solver adapter (OSQP or DAQP): each offers time_limit_setter
    setter = qp.time_limit_setter() if qp is not None else None
    if setter is not None:
        from lpv_mpc_controller.qp_solver import osqp_time_limit
        qp.budget_s = budget_s
        setter(osqp_time_limit(budget_s))


class Realtime(Policy):
    """The host also offers ``create_timer``, ``get_clock``, ``sim_time``, ``core`` and ``internal_error``."""
    name = REALTIME
    realtime = True

    def __init__(self, host):
        super().__init__(host)
        self.latest = None  # the latest accepted state
        self.due_ns = None  # node time the next tick is due (None: before the first command)
        self.rate = ClockRate()
        self.budget_scale = 1.0  # the factor the real-time budget is given (>= 1)

    def start(self) -> None:
        # a long re-plan (a new path of some km) runs off the control step: no late commands
        self.host.core.paths.plan_in_background()
        self.host.create_timer(self.host.cfg.mpc.ts, self.on_tick)

    def accept(self, s) -> None:
        self.latest = s

    def on_tick(self) -> None:
        try:
            self._tick()
        except Exception as exc:  # noqa: BLE001
            self.host.internal_error("control timer", exc)

    def late_ticks(self, now_ns: int) -> int:
        """The due times this tick at ``now_ns`` passed without a tick (each a deadline miss);
        moves the due time on."""
        if self.due_ns is None:
            return 0
        if now_ns < self.due_ns - self.ts_ns:  # the clock went back (a simulator restarted): re-anchor
            self.due_ns = now_ns
        missed = 0
        while now_ns - self.due_ns >= self.ts_ns:
            self.due_ns += self.ts_ns
            missed += 1
        self.due_ns += self.ts_ns
        return missed

    def _tick(self) -> None:
        h = self.host
        now_ns = h.get_clock().now().nanoseconds
        self._scale_budget(time.perf_counter(), now_ns)
        missed = self.late_ticks(now_ns)
        h.counters.deadline_misses += missed
        s = self.latest
        if s is None or (h.inputs.waypoints is None and h.last_cmd is None):
            return  # the wall tick names what is missing
        if s.t_ns == h.last_used:  # no new state since the last step: the core predicts it to now
            h.counters.no_new_state += 1
        if h.step(s, late=missed > 0) and self.due_ns is None:
            self.due_ns = now_ns + self.ts_ns  # the first command: deadlines count from here

    def _scale_budget(self, wall_s: float, now_ns: int) -> None:
        if not self.host.sim_time:
            return
        self.budget_scale = max(1.0, self.rate.tick(wall_s, now_ns))
        mpc = self.host.core.mpc
        budget = mpc.cfg.mpc.time_budget * mpc.cfg.mpc.ts * self.budget_scale
        if abs(mpc.budget_s - budget) > 0.05 * budget:  # not at every tick's jitter
            set_time_budget(mpc, budget)

    def wait_bound(self) -> float:
        return self.host.p.start_timeout

    def wait_since(self, s, first_state_wall):
        return first_state_wall

    def core_now(self, now_ns: int):
        return now_ns

    def stale(self, s, now_ns: int) -> str | None:
        timeout = self.host.p.state_timeout
        age = (now_ns - s.t_ns) / NS_PER_S
        if age > timeout:
            return f"state is {age:.3f} s old (stamp {fmt_s(s.t_ns)}, timeout {timeout:g} s)"
        return None

    def command_time(self, s, now_ns: int) -> int:
        return now_ns

    def latency_ms(self, s, receive_ms: float, pub_ns: int) -> float:
        # node clock at publication minus the state's stamp (includes transport and age)
        return (pub_ns - s.t_ns) / 1e6
