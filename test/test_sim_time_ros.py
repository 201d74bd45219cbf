"""The real-time controller under a foreign simulator's /clock (docs/controller_node.md, Modes):
this test is the simulator, not in lock-step with the controller. Its node publishes /clock at a
real-time factor of 0.5 and of 2 (wall ticks of 10 ms, simulated time advanced by 10 ms x the
factor), best-effort Odometry at 50 Hz of simulated time and, once a simulated second, an untimed
nav_msgs/Path with default QoS stamped anew (a Nav2-style planner). The controller runs in
``realtime`` mode with ``use_sim_time``, as a user would run it in such a stack.

Asserted are relations of the counters, never wall-clock durations: between any two of the
controller's debug statuses received (stamped with the node clock of their step), the periods of
simulated time equal the steps plus the deadline misses counted, to less than one period (a tick
starts within a period of its due time, or it is a miss): no miss is counted where no tick was
late in simulated time, and every late tick is one; the re-stamped path is not counted as a new bad path; the wall-clock
budget is scaled by the measured 1 / real-time factor at 0.5 and never below the real-time one.
"""
import json
import os
import sys
import threading

import numpy as np
import pytest

import domains

rclpy = pytest.importorskip("rclpy")
from ros_support import SpinningNode  # noqa: E402

from av_foundation import params as P  # noqa: E402
from av_foundation.ros import conv as C  # noqa: E402
from lpv_mpc_av import procs  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

LIB = os.path.join(sys.prefix, "lib", "lpv_mpc_av")
CFG = P.default_controller_config()
TS_NS = CFG.mpc.ts_ns
WALL_TICK_S = 0.01
SPEED = 10.0
RUN_S = 6.0  # simulated seconds recorded after the controller's first step


class Simulator(SpinningNode):
    """/clock, the vehicle's odometry (moving along x at SPEED), the planner's untimed path."""

    def __init__(self, domain_id, rtf):
        self.rtf = rtf
        self.sim_ns = 1_000_000_000
        self.next_odom = self.next_path = self.sim_ns
        self.debug = []          # (header stamp ns, values) of controller/debug
        self.lock = threading.Lock()
        self.running = True
        super().__init__("foreign_simulator", domain_id, period=0.005)

    def setup(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry, Path
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        n = self.node
        self.clock_pub = n.create_publisher(Clock, "/clock", 10)
        self.odom_pub = n.create_publisher(Odometry, "/vehicle/state",
                                           QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.path_pub = n.create_publisher(Path, "/reference/path", 10)  # default QoS
        n.create_subscription(DiagnosticArray, "/controller/debug", self.on_debug, 1000)
        self.Clock = Clock
        xs = np.linspace(0.0, 2000.0, 2001)
        self.path_xy = (xs, 0.0 * xs)
        n.create_timer(WALL_TICK_S, self.on_wall)

    def on_wall(self):
        if not self.running:
            return
        self.sim_ns += int(round(WALL_TICK_S * self.rtf * 1e9))
        m = self.Clock()
        C.set_stamp(m.clock, self.sim_ns)
        self.clock_pub.publish(m)
        while self.next_odom <= self.sim_ns:
            t = self.next_odom
            x = np.array([SPEED, 0.0, 0.0, 0.0, SPEED * (t - 1_000_000_000) / 1e9, 0.0])
            self.odom_pub.publish(C.state_msg(t, x))
            self.next_odom += 20_000_000
        if self.next_path <= self.sim_ns:
            self.path_pub.publish(self.untimed_path(self.sim_ns))
            self.next_path += 1_000_000_000

    def untimed_path(self, stamp_ns):
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path
        msg = Path()
        msg.header.frame_id = "map"
        C.set_stamp(msg.header.stamp, stamp_ns)
        for xi, yi in zip(*self.path_xy):
            ps = PoseStamped()
            ps.header.frame_id = "map"
            C.set_stamp(ps.header.stamp, stamp_ns)  # every pose stamped alike: untimed
            ps.pose.position.x, ps.pose.position.y = float(xi), float(yi)
            ps.pose.orientation.w = 1.0
            msg.poses.append(ps)
        return msg

    def on_debug(self, arr):
        values = {kv.key: kv.value for kv in arr.status[0].values}
        with self.lock:
            self.debug.append((C.stamp_ns(arr.header.stamp), values))
            if self.debug[0][0] + RUN_S * 1e9 <= self.debug[-1][0]:
                self.running = False  # the clock stops: no more ticks

    def records(self):
        with self.lock:
            return list(self.debug)


@pytest.mark.parametrize("rtf, offset", [(0.5, 36), (2.0, 37)])
def test_counters_on_simulated_time_at_a_real_time_factor(tmp_path, rtf, offset):
    exe = os.path.join(LIB, "controller")
    assert os.access(exe, os.X_OK), f"{exe} missing: run `make venv`"
    dom = domains.domain(offset)
    summary = tmp_path / "summary.json"
    sim = Simulator(dom, rtf)
    ctl = procs.start("controller", [exe, "--ros-args", "-p", "mode:=realtime", "-p", "use_sim_time:=true",
                                     "-p", f"summary_json:={summary}"],
                      env=procs.ros_env(dom), log_dir=tmp_path, timeout_s=400.0)
    try:
        done = threading.Event()
        for _ in range(3000):  # the controller's start-up (numba cache) and RUN_S of simulated time
            if not sim.running or ctl.poll() is not None:
                break
            done.wait(0.1)
        assert not sim.running, "the run did not finish:\n" + ctl.log_text()[-3000:]
        done.wait(1.0)  # the last debug statuses in flight
    finally:
        code = ctl.stop()
        sim.close()
    assert code == 0, ctl.log_text()[-3000:]
    rec = sim.records()
    assert len(rec) >= 0.5 * RUN_S * 1e9 / TS_NS  # (received over the loopback; most of them)
    # a tick starts at or after its due time, less than a period after it (or it is late: a
    # miss): between two steps' start times the due times passed differ from the periods of
    # simulated time by less than one
    periods = steps = misses = 0
    for (t0, v0), (t1, v1) in zip(rec, rec[1:]):
        gap = (t1 - t0) / TS_NS
        d_steps = int(v1["steps"]) - int(v0["steps"])
        d_miss = int(v1["deadline_misses"]) - int(v0["deadline_misses"])
        assert abs(gap - (d_steps + d_miss)) < 1, (t0, t1, v0, v1)
        if d_steps == 1:  # the later step's tick passed due times exactly when misses were counted
            assert (v1["deadline_missed"].lower() == "true") == (d_miss > 0)
        steps, misses = steps + d_steps, misses + d_miss
    periods = (rec[-1][0] - rec[0][0]) / TS_NS
    assert abs(periods - (steps + misses)) < 1
    s = json.loads(summary.read_text())
    assert s["steps"] >= int(rec[-1][1]["steps"]) and s["bad_paths"] == 0 and s["internal_errors"] == 0
    assert s["paths"] >= 3  # the re-stamped path came again and again
    base_ms = CFG.mpc.time_budget * CFG.mpc.ts * 1e3
    assert s["time_budget_ms"] >= base_ms * (1.0 - 1e-9)
    if rtf < 1:
        assert s["time_budget_ms"] >= 1.5 * base_ms  # 100 ms of wall time per 50 ms period
    print(f"rtf {rtf}: {periods:.2f} periods of simulated time, {steps} steps, {misses} deadline misses, "
          f"budget {s['time_budget_ms']:.1f} ms")
