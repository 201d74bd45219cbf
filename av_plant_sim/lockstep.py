"""The plant node's lock-step timing (``mode:=lockstep``): the plant owns simulated time.

t0 is ``start_time_ns`` (default: the wall clock at the plant's start, rounded to a whole second).
The plant publishes /clock and the state for t_k = t0 + k ts, waits for the command stamped t_k,
integrates one control period ``ts`` and publishes t_k+1. It starts sending once the controller
is there (``min_subscribers`` vehicle/state subscribers and a control/command publisher, then
``start_delay`` wall seconds), re-sends the current state if no command came within
``resend_period`` wall seconds, and ends after ``duration`` (default: the scenario's). The
trajectory relative to t0 equals :func:`lpv_mpc_av.sim.simulate` of the same scenario and
controller.
"""
from __future__ import annotations

import math
import time

from av_foundation.msg_math import NS_PER_S
from av_foundation.ros import conv as C
from av_foundation.ros.params import LOCKSTEP
from av_plant_sim.policy import TimingPolicy
from av_plant_sim.vehicle import PlantDomainError

TICK_S = 0.02              # the steady-clock timer that sends and re-sends
DIVERGENCE_CHECK_STEPS = 20  # the distance to the reference is checked every this many steps


def wall_origin_ns(now_ns: int | None = None) -> int:
    """The lock-step default origin: the wall clock rounded to a whole second (never 0)."""
    now_ns = time.time_ns() if now_ns is None else int(now_ns)
    return max(NS_PER_S, (now_ns + NS_PER_S // 2) // NS_PER_S * NS_PER_S)


class Lockstep(TimingPolicy):
    """One control period per command, on simulated time; see the module docstring."""

    MODE = LOCKSTEP
    SIM_TIME_REASON = "the plant owns /clock"

    def __init__(self, node, v: dict, start_ns: int):
        self.node = node
        if node.get_parameter("use_sim_time").value:
            node.get_logger().warning("use_sim_time is true, but in lockstep the plant owns /clock: "
                                      "its stamps come from its own step counter")
        node.origin_ns = start_ns or wall_origin_ns()
        self.ts_ns, self.ts = node.ts_ns, node.ts
        self.steps = int(round(node.duration * NS_PER_S / self.ts_ns))
        self.k = 0
        self.waiting = False          # a state is out, its command not yet in
        self.sending = False          # the t0 state is being sent (the controller is there)
        self.min_subscribers = v["min_subscribers"]
        self.start_delay = v["start_delay"]
        self.ready_since = None
        self.last_pub = 0.0
        self.clock_subs = 0
        self.resends = 0
        node.publish_clock(node.origin_ns)  # sim-time nodes get t0 at once
        node.create_timer(TICK_S, self.tick, clock=node.steady)
        node.get_logger().info(
            f"lockstep: {node.plant_cfg.label()}, {node.reference.name}, {self.steps} steps of {self.ts:g} s "
            f"({node.duration:g} s) from t0 = {node.origin_ns / NS_PER_S:.3f} s, x0 = "
            f"{[round(e, 4) for e in node.plant.x]}; holding at t0 until the first command on "
            f"{node.resolve_topic_name(C.COMMAND)}")

    def t_k(self) -> int:
        return self.node.origin_ns + self.k * self.ts_ns

    def resend_period(self) -> float:
        return self.node.get_parameter("resend_period").value  # settable at run time

    def publish_step(self):
        t = self.t_k()
        # the state first: the controller answers it (its clock only serves the staleness check)
        self.node.publish_state(t)
        self.node.publish_clock(t)
        self.last_pub = time.monotonic()
        self.waiting = True

    def tick(self):
        node = self.node
        if node.exit_code is not None:
            return
        if not self.sending:
            self.wait_for_controller()
            return
        if self.waiting and time.monotonic() - self.last_pub > self.resend_period():
            self.resends += 1
            if not node.started:
                node.log_waiting("the t0 state is out, no command for it yet (the controller may still be "
                                 "starting: the first numba compile takes a while)")
            self.publish_step()

    def wait_for_controller(self):
        """Before the t0 state goes out: /clock at t0 for new sim-time nodes, and the controller
        looked for (its vehicle/state subscription and control/command publisher)."""
        node = self.node
        subs = node.clock_pub.get_subscription_count()
        if subs > self.clock_subs or time.monotonic() - self.last_pub > self.resend_period():
            node.publish_clock(node.origin_ns)  # a new sim-time node gets t0
            self.last_pub = time.monotonic()
        self.clock_subs = subs
        n_sub = node.state_pub.get_subscription_count()
        n_cmd = node.count_publishers(C.COMMAND)
        if not (n_sub >= self.min_subscribers and n_cmd >= 1):
            self.ready_since = None
            node.log_waiting(f"waiting for the controller ({n_sub} of {self.min_subscribers} "
                             f"{node.resolve_topic_name(C.STATE)} subscribers, {n_cmd} "
                             f"{node.resolve_topic_name(C.COMMAND)} publishers)")
            return
        if self.ready_since is None:
            self.ready_since = time.monotonic()
        if time.monotonic() - self.ready_since < self.start_delay:
            return
        self.sending = True
        node.get_logger().info("controller found: sending the t0 state")
        if self.steps == 0:
            node.start(node.origin_ns)
            node.finish()
            return
        self.publish_step()

    def on_command(self, t_ns: int, u) -> None:
        if not (self.sending and self.waiting) or t_ns != self.t_k():
            return  # a duplicate or a stale command
        node = self.node
        if not node.started:
            node.start(node.origin_ns)
        self.waiting = False
        self.advance(u)

    def advance(self, u):
        node = self.node
        k = self.k
        x = node.plant.x
        node.rows.append((self.t_k(), x, (float(u[0]), float(u[1]))))
        try:
            node.plant.step(u, self.ts)
        except PlantDomainError as exc:
            node.aborted = f"plant left its domain at t = {(k + 1) * self.ts:.2f} s: {exc}"
            node.finish()
            return
        self.k = k + 1
        if node.abort_error_m and k % DIVERGENCE_CHECK_STEPS == 0:
            node.check_divergence((k + 1) * self.ts)
        if self.k >= self.steps or node.aborted:
            node.finish()
            return
        self.publish_step()

    def end(self):
        t = self.t_k()
        return t, (t, self.node.plant.x, (math.nan, math.nan))

    def interrupted_row(self):
        return self.end()[1] if self.node.started else None

    def summary(self, sim_s: float, wall_s: float) -> str:
        return (f", {sim_s / wall_s:.1f}x real time" if wall_s > 0 else "") + f", {self.resends} states re-sent"
