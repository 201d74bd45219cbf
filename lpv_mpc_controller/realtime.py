"""Real-time mode: a timer at 1/Ts (node clock) computes from the latest accepted state and path.

A step that ends after its period is a deadline miss (so is a tick that never ran because the
previous step overran); after the first command a state older than ``state_timeout`` gets the
safe command; a state older than the tick is predicted to it by the core with the commands
already sent (ControllerCore.compute's ``now_ns``).
"""
from __future__ import annotations

import time

from av_foundation.msg_math import NS_PER_S
from lpv_mpc_controller.node_params import REALTIME
from lpv_mpc_controller.policy import Policy
from lpv_mpc_controller.status import fmt_s


class Realtime(Policy):
    """The host also offers ``create_timer`` and ``internal_error``."""
    name = REALTIME
    realtime = True

    def __init__(self, host):
        super().__init__(host)
        self.latest = None  # the latest accepted state
        self.tick0 = None   # perf_counter of the first tick
        self.tick_n = 0

    def start(self) -> None:
        self.host.create_timer(self.host.cfg.mpc.ts, self.on_tick)

    def accept(self, s) -> None:
        self.latest = s

    def on_tick(self) -> None:
        try:
            self._tick()
        except Exception as exc:  # noqa: BLE001
            self.host.internal_error("control timer", exc)

    def _tick(self) -> None:
        h = self.host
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
                h.counters.deadline_misses += 1
        s = self.latest
        if s is None or (h.inputs.waypoints is None and h.last_cmd is None):
            return  # the wall tick names what is missing
        if s.t_ns == h.last_used:  # no new state since the last step: the core predicts it to now
            h.counters.no_new_state += 1
        h.step(s, deadline=self.tick0 + (self.tick_n + 1) * period)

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
