"""The plant node's real-time timing (``mode:=realtime``, the default): the node clock.

Before the first command the held initial state is published at ``publish_rate``, stamped with the
current time, once vehicle/state has ``min_subscribers`` subscribers (the controller; and the
recorder: ``lpv-mpc run --bag`` sets 2) and vehicle/start ``start_subscribers`` subscribers (the
reference node) for ``start_settle`` seconds (DDS discovery is not symmetric: so the reference
hears t0 at once, and no controller answers a held vehicle for long); t0 is the first command's
arrival. Then the plant integrates at ``integration_rate`` with the latest command held (a wall
gap in substeps of at most 1 / ``integration_rate``), publishes at ``publish_rate`` and ends after
``duration`` seconds of the run's clock (the node clock less the starvation pauses).

The command watchdog (``command_timeout``, ``watchdog_deceleration``) and starvation (``max_gap``)
are :mod:`av_plant_sim.faults`; their status goes to /diagnostics (``<node>: plant``).
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration

from av_foundation.msg_math import NS_PER_S
from av_foundation.ros import conv as C
from av_foundation.ros import qos as Q
from av_foundation.ros import topics as T
from av_foundation.ros.params import REALTIME, ConfigError
from av_foundation.ros.topics import START
from av_plant_sim.faults import STATUS_PERIOD_NS, WATCHDOG_VX_MARGIN, Faults
from av_plant_sim.policy import TimingPolicy
from av_plant_sim.vehicle import PlantDomainError

ABORT_CHECK_PERIOD_NS = NS_PER_S  # the distance to the reference is checked this often
START_ACK_LATE_S = 0.2            # vehicle/start acknowledged later than this after t0: a warning
START_ACK_WARN_S = 1.0            # ... and not acknowledged this long after t0: another


class Realtime(TimingPolicy):
    """Integrate on the node clock with the latest command held; see the module docstring."""

    MODE = REALTIME
    SIM_TIME_REASON = "the run's times are on the node clock"

    def __init__(self, node, v: dict, start_ns: int):
        if start_ns:
            raise ConfigError("start_time_ns is for lockstep; in realtime the time origin is the first "
                              "command's arrival (leave it 0)")
        self.node = node
        self.u_hold = (0.0, node.vehicle.mu * node.vehicle.g)
        self.t_state_ns = None
        self.next_check_ns = None
        self.start_subscribers = v["start_subscribers"]
        self.start_settle = v["start_settle"]
        self.min_subscribers = v["min_subscribers"]
        self.start_ready_since = None  # wall time since the vehicle/start subscribers are matched
        self.start_acked = None        # wall seconds from the start until every subscriber acknowledged it
        self.ack_warned = False
        self.period_ns = max(1, int(round(NS_PER_S / v["integration_rate"])))
        self.paused_ns = 0             # starvation gaps: the run's clock stood still
        self.faults = Faults(v["command_timeout"], v["watchdog_deceleration"], v["max_gap"],
                             node.plant.vx_min_domain + WATCHDOG_VX_MARGIN, node.vehicle.mu * node.vehicle.g)
        self.diag_pub = node.create_publisher(DiagnosticArray, T.DIAGNOSTICS, Q.offered(T.DIAGNOSTICS))
        self.status_name = f"{node.get_fully_qualified_name()}: plant"
        self.last_status_ns = None
        node.create_timer(1.0 / v["integration_rate"], self.integrate)
        node.create_timer(1.0 / v["publish_rate"], self.publish)
        node.get_logger().info(
            f"realtime: {node.plant_cfg.label()}, {node.reference.name}, {node.duration:g} s from the first "
            f"command, integrating at {v['integration_rate']:g} Hz, publishing at {v['publish_rate']:g} Hz; "
            f"holding at the initial state until the first command on {node.resolve_topic_name(C.COMMAND)}")

    def start_ready(self) -> bool:
        """vehicle/state has min_subscribers matched, and vehicle/start its subscribers, matched
        for start_settle seconds."""
        node = self.node
        if node.state_pub.get_subscription_count() < self.min_subscribers:
            self.start_ready_since = None
            return False
        if not self.start_subscribers:
            return True
        if node.start_pub.get_subscription_count() < self.start_subscribers:
            self.start_ready_since = None
            return False
        now = time.monotonic()
        if self.start_ready_since is None:
            self.start_ready_since = now
        return now - self.start_ready_since >= self.start_settle

    def on_command(self, t_ns: int, u) -> None:
        node = self.node
        if not node.started and not self.start_ready():
            node.log_waiting(f"a command arrived, but {node.resolve_topic_name(START)} has "
                             f"{node.start_pub.get_subscription_count()} of {self.start_subscribers} subscribers "
                             f"(matched for {self.start_settle:g} s): the reference node would not learn t0 "
                             "(start_subscribers:=0 if your reference does not use vehicle/start)")
            return  # held: discovery is still going on
        self.u_hold = (float(u[0]), float(u[1]))
        now = node.get_clock().now().nanoseconds
        ended = self.faults.command(now)
        if ended is not None:
            node.get_logger().info(f"commands resumed after {ended:.2f} s under the command watchdog")
        if not node.started:
            t0 = node.get_clock().now().nanoseconds
            self.t_state_ns = t0
            self.next_check_ns = t0 + ABORT_CHECK_PERIOD_NS
            node.start(t0)
            node.rows.append((t0, node.plant.x, self.u_hold))
            node.publish_state(t0)

    def check_start_acked(self) -> None:
        if self.start_acked is not None or not self.start_subscribers:
            return
        node = self.node
        since = time.monotonic() - node.t_wall0
        if node.start_pub.wait_for_all_acked(Duration(seconds=0)):
            self.start_acked = since
            if since > START_ACK_LATE_S:
                node.get_logger().warning(f"{node.resolve_topic_name(START)} was acknowledged {since:.2f} s after "
                                          "t0: until then the reference's windows started at their own time")
        elif since > START_ACK_WARN_S and not self.ack_warned:
            self.ack_warned = True
            node.get_logger().warning(f"{node.resolve_topic_name(START)} not acknowledged {since:.1f} s after t0")

    def run_s(self, t_ns: int) -> float:
        """Seconds of the run's clock at node-clock time t_ns (the starvation pauses left out)."""
        return (t_ns - self.node.origin_ns - self.paused_ns) / NS_PER_S

    def integrate(self):
        node = self.node
        if node.exit_code is not None or not node.started or node.aborted:
            return
        now = node.get_clock().now().nanoseconds
        if now <= self.t_state_ns:
            return
        faults = self.faults
        if faults.starved(now - self.t_state_ns, now):
            gap = (now - self.t_state_ns) / NS_PER_S
            self.paused_ns += now - self.t_state_ns
            node.get_logger().warning(f"plant starved for {gap:.2f} s (machine overloaded; max_gap "
                                      f"{faults.max_gap_ns / NS_PER_S:g} s): the gap is not integrated, the run's "
                                      f"clock paused at t = {self.run_s(now):.2f} s, the state held")
            self.t_state_ns = now
            self.report(now)
            return
        t = self.t_state_ns
        try:
            while t < now:
                h_ns = min(self.period_ns, now - t)
                h = h_ns / NS_PER_S
                fired = faults.fires
                u = faults.input(t, self.u_hold, node.plant.x[0], h)
                if faults.fires != fired:
                    node.get_logger().warning(faults.status(t)[1])
                if u is not None:
                    node.plant.step(u, h)
                t += h_ns
        except PlantDomainError as exc:
            node.aborted = f"plant left its domain at t = {self.run_s(t):.2f} s: {exc}"
            node.finish()
            return
        self.t_state_ns = now
        self.report(now)
        if node.abort_error_m and now >= self.next_check_ns:
            self.next_check_ns = now + ABORT_CHECK_PERIOD_NS
            node.check_divergence(self.run_s(now))
            if node.aborted:
                node.finish()
                return
        if self.run_s(now) >= node.duration:
            node.finish()

    def report(self, now_ns: int) -> None:
        """The /diagnostics status: about once a second, at once when the faults changed."""
        faults = self.faults
        if not faults.changed and self.last_status_ns is not None and now_ns - self.last_status_ns < STATUS_PERIOD_NS:
            return
        faults.changed = False
        self.last_status_ns = now_ns
        level, message = faults.status(now_ns)
        values = {"run_s": self.run_s(now_ns), **faults.values(now_ns)}
        self.diag_pub.publish(C.diagnostic_array(now_ns, self.status_name, level, message, values))

    def publish(self):
        node = self.node
        if node.exit_code is not None:
            return
        if not node.started:  # holding: the initial state, stamped now
            if not self.start_ready():
                # no state yet, so no controller winds up against a vehicle that does not move
                node.log_waiting(f"waiting for {node.resolve_topic_name(C.STATE)} to have {self.min_subscribers} "
                                 f"subscriber(s) ({node.state_pub.get_subscription_count()} now) and "
                                 f"{node.resolve_topic_name(START)} {self.start_subscribers} "
                                 f"for {self.start_settle:g} s (the reference node; "
                                 f"{node.start_pub.get_subscription_count()} now) before publishing the state")
                return
            node.publish_state(node.get_clock().now().nanoseconds)
            n_cmd = node.count_publishers(C.COMMAND)
            node.log_waiting(f"no command on {node.resolve_topic_name(C.COMMAND)} yet ({n_cmd} publishers; "
                             f"{node.state_pub.get_subscription_count()} {node.resolve_topic_name(C.STATE)} "
                             "subscribers)")
            return
        self.check_start_acked()
        t = self.t_state_ns
        rows = node.rows
        if rows and rows[-1][0] == t:
            return
        rows.append((t, node.plant.x, self.u_hold))
        node.publish_state(t)

    def end(self):
        t = self.t_state_ns if self.t_state_ns is not None else self.node.origin_ns
        rows = self.node.rows
        return t, None if rows and rows[-1][0] == t else (t, self.node.plant.x, self.u_hold)

    def info(self) -> dict:
        return {"start_acked_s": self.start_acked, **self.faults.info(self.t_state_ns)}

    def summary(self, sim_s: float, wall_s: float) -> str:
        return self.faults.summary(self.t_state_ns)
