"""The real-time plant node against faults of the stack around it (av_plant_sim.faults): a
command publisher that goes silent (the command watchdog stops the vehicle at the configured
deceleration and lets go when commands return) and a plant process that gets no CPU for seconds
(SIGSTOP: the gap is not integrated, the run is reported as starved). The plant runs as its own
process; the test node publishes the commands and records vehicle/state and /diagnostics."""
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import domains
import waits

pytest.importorskip("rclpy")

from av_foundation import params as P  # noqa: E402
from av_foundation.msg_math import NS_PER_S  # noqa: E402
from av_foundation.references import make_reference  # noqa: E402
from av_foundation.ros import conv as C  # noqa: E402
from av_plant_sim.trajectory import read_trajectory, trajectory_info  # noqa: E402
from lpv_mpc_av import procs, run_outcome  # noqa: E402
from ros_support import SpinningNode  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

VX0 = 10.0
MUG = P.VehicleParams().mu * P.VehicleParams().g   # the command that keeps Vx on a straight line
DECEL = 3.0
TIMEOUT = 0.25


def domain(offset: int) -> int:
    """Offsets 30-39 (test/domains.py), shared with the files that run one after another."""
    return domains.domain(30 + offset % 10)


class Driver(SpinningNode):
    """Publishes ``self.u`` at 20 Hz while ``self.sending``; records states and plant statuses."""

    def setup(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        self.lock = threading.Lock()
        self.states, self.statuses = [], []
        self.u, self.sending, self.sent = (0.0, MUG), True, []
        self.pub = self.node.create_publisher(JointState, C.COMMAND, 10)
        self.node.create_subscription(Odometry, C.STATE, self.on_state,
                                      QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diag, 50)
        from std_msgs.msg import Header
        from av_foundation.ros import qos as Q
        from av_foundation.ros import topics as T
        self.t0 = None
        self.node.create_subscription(Header, T.START, self.on_start, Q.requested(T.START))
        self.node.create_timer(0.05, self.tick)

    def tick(self):
        if self.sending:
            now = self.node.get_clock().now().nanoseconds
            self.pub.publish(C.command_msg(now, self.u))
            with self.lock:
                self.sent.append((now, self.u))

    def on_start(self, msg):
        self.t0 = C.stamp_ns(msg.stamp)

    def wait_start(self, proc, timeout: float) -> int:
        """Until the plant published vehicle/start (its first command arrived); t0."""
        end = time.monotonic() + waits.patient(timeout)
        while self.t0 is None:
            assert proc.poll() is None, f"the plant exited with {proc.returncode}"
            assert time.monotonic() < end, "the plant did not start"
            time.sleep(0.02)
        return self.t0

    def on_state(self, msg):
        with self.lock:
            self.states.append(C.state_from_msg(msg))

    def on_diag(self, msg):
        for st in msg.status:
            if st.name.endswith(": plant"):
                lvl, text, values = C.diagnostic_values(msg)[0]
                with self.lock:
                    self.statuses.append((C.stamp_ns(msg.header.stamp), lvl, text, values))

    def last_stamp(self) -> int:
        with self.lock:
            return self.states[-1][0] if self.states else 0

    def wait_stamp(self, t_ns: int, proc, timeout: float) -> None:
        """Until a state stamped >= t_ns came (progress, not wall time); bounded."""
        end = time.monotonic() + waits.patient(timeout)
        while self.last_stamp() < t_ns:
            assert proc.poll() is None, f"the plant exited with {proc.returncode}"
            assert time.monotonic() < end, f"no state stamped {t_ns} yet (last {self.last_stamp()})"
            time.sleep(0.02)


def start_plant(tmp_path, dom: int, duration: float, extra=()):
    csv = tmp_path / "trajectory.csv"
    log = open(tmp_path / "plant.log", "w")
    args = [sys.executable, "-m", "av_plant_sim.node", "--ros-args", "-p", "scenario:=ramp",
            "-p", f"initial_state:=[{VX0}, 0.0, 0.0, 0.0, 0.0, 0.0]", "-p", f"duration:={duration}",
            "-p", "start_subscribers:=0", "-p", "abort_error_m:=0.0", "-p", f"trajectory_csv:={csv}",
            "-p", f"command_timeout:={TIMEOUT}", "-p", f"watchdog_deceleration:={DECEL}", *extra]
    proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=procs.ros_env(dom))
    return proc, csv


def finish(proc, timeout=60.0) -> int:
    try:
        return proc.wait(timeout=waits.patient(timeout))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def vx_slope_check(t_ns, vx, lo_ns, hi_ns, slope):
    """Vx over the rows stamped in [lo_ns, hi_ns] changes at ``slope`` per second of stamp time;
    the tolerance follows from the stamps (1 ns resolution per row, float rounding per step)."""
    sel = (t_ns >= lo_ns) & (t_ns <= hi_ns)
    assert sel.sum() >= 20, f"only {sel.sum()} rows in the window"
    t, v = t_ns[sel], vx[sel]
    dt = (t[-1] - t[0]) / NS_PER_S
    tol = abs(slope) * len(t) / NS_PER_S + 1e-9 * len(t)
    assert abs((v[-1] - v[0]) - slope * dt) <= tol, (v[-1] - v[0], slope * dt, tol)
    # and every step on the way
    dv = np.diff(v) - slope * np.diff(t) / NS_PER_S
    assert np.max(np.abs(dv)) <= abs(slope) / NS_PER_S + 1e-9


def test_command_watchdog_stops_the_vehicle_and_lets_go_when_commands_return(tmp_path):
    dom = domain(7)
    driver = Driver("faults_driver", dom)
    proc, csv = start_plant(tmp_path, dom, 6.0)
    try:
        t_start = driver.wait_start(proc, 60.0)
        driver.wait_stamp(t_start + NS_PER_S, proc, 30.0)      # 1 s of commands
        driver.sending = False
        with driver.lock:
            last_sent = driver.sent[-1][0]
        driver.wait_stamp(last_sent + 2 * NS_PER_S, proc, 30.0)  # 2 s of silence
        driver.u = (0.0, MUG + 1.0)
        driver.sending = True
        with driver.lock:
            n_sent = len(driver.sent)
        end = time.monotonic() + waits.patient(10.0)
        while len(driver.sent) == n_sent:
            assert time.monotonic() < end
            time.sleep(0.01)
        first_resumed = driver.sent[n_sent][0]
        assert finish(proc) == 0, (tmp_path / "plant.log").read_text()
    finally:
        driver.close()
        if proc.poll() is None:
            proc.kill()
    t_ns, states, _inputs, aborted = read_trajectory(csv)
    info = trajectory_info(csv)
    assert not aborted
    vx = states[:, 0]
    warns = [s for s in driver.statuses if s[1] == 1 and "command watchdog" in s[2]]
    assert warns, driver.statuses
    assert "no command for" in warns[0][2] and f"{DECEL:g} m/s^2" in warns[0][2]
    t_warn = warns[0][0]
    assert t_warn >= last_sent + TIMEOUT * NS_PER_S
    # under the watchdog: Vx falls at DECEL (a straight line: exact up to rounding)
    vx_slope_check(t_ns, vx, t_warn, first_resumed, -DECEL)
    # commands again: the OK status, then the resumed command (+1 m/s^2 net) is applied
    oks = [s for s in driver.statuses if s[1] == 0 and s[0] > t_warn]
    assert oks and oks[0][3]["watchdog_fires"] == "1", driver.statuses
    vx_slope_check(t_ns, vx, oks[0][0], t_ns[-1], 1.0)
    assert int(info["watchdog_fires"]) == 1
    assert 1.0 < float(info["watchdog_s"])
    assert np.all(vx > 0.5)
    # the run's outcome says so
    result = {"outcome": "completed", "issues": []}
    run_outcome.add_trajectory(result, csv, make_reference("ramp"), P.thesis_preset("ramp", "lpv"), sim=False)
    assert result["watchdog"]["fires"] == 1
    assert "command watchdog fired 1x" in run_outcome.faults_text(result)


def test_a_watchdog_stop_is_clamped_at_the_domain_limit(tmp_path):
    """Silence from the start: Vx falls to just above vx_min_domain and stays there, never below."""
    dom = domain(8)
    driver = Driver("faults_driver", dom)
    proc, csv = start_plant(tmp_path, dom, 5.0, ("-p", "watchdog_deceleration:=20.0"))
    try:
        driver.wait_start(proc, 60.0)
        driver.sending = False
        assert finish(proc) == 0, (tmp_path / "plant.log").read_text()
    finally:
        driver.close()
    t_ns, states, _inputs, aborted = read_trajectory(csv)
    assert not aborted
    vx = states[:, 0]
    assert np.min(vx) >= 0.5 and np.all(np.diff(vx) <= 1e-12)
    assert abs(vx[-1] - 0.55) < 1e-9 and np.all(states[-20:] == states[-1])  # clamped and held


def test_a_starved_plant_pauses_the_run_and_says_so(tmp_path):
    dom = domain(9)
    driver = Driver("faults_driver", dom)
    driver.u = (0.02, MUG)  # a gentle curve: Vy, psi, X, Y all move
    proc, csv = start_plant(tmp_path, dom, 4.0)
    try:
        t_start = driver.wait_start(proc, 60.0)
        driver.wait_stamp(t_start + NS_PER_S, proc, 30.0)
        os.kill(proc.pid, signal.SIGSTOP)
        stopped = time.time_ns()
        time.sleep(3.0)
        os.kill(proc.pid, signal.SIGCONT)
        driver.wait_stamp(stopped + 3 * NS_PER_S + NS_PER_S // 2, proc, 30.0)
        assert finish(proc) == 0, (tmp_path / "plant.log").read_text()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
        driver.close()
    t_ns, states, _inputs, aborted = read_trajectory(csv)
    info = trajectory_info(csv)
    assert not aborted
    assert int(info["starvations"]) == 1 and float(info["starved_s"]) >= 2.9
    # physical: no row moves the vehicle further than 1 s (max_gap) at its speed would
    step = np.hypot(np.diff(states[:, 4]), np.diff(states[:, 5]))
    assert np.max(step) <= VX0 * 1.0, np.max(step)
    assert np.max(np.abs(np.diff(states[:, 0]))) < 0.1
    gap = int(np.argmax(np.diff(t_ns)))
    dt_gap = (t_ns[gap + 1] - t_ns[gap]) / NS_PER_S
    # the state held across it: the vehicle moved only for the time outside the starvation
    assert dt_gap >= 2.9 and step[gap] <= VX0 * (dt_gap - float(info["starved_max_s"])) + 1e-6, step[gap]
    # the run's clock paused: 4 s of run time took at least 4 + 2.9 s of stamps
    assert (t_ns[-1] - t_ns[0]) / NS_PER_S >= 6.9
    starved = [s for s in driver.statuses if s[1] == 1 and "plant starved for" in s[2]]
    assert starved and "machine overloaded" in starved[0][2]
    result = {"outcome": "completed", "issues": []}
    run_outcome.add_trajectory(result, csv, make_reference("ramp"), P.thesis_preset("ramp", "lpv"), sim=False)
    run_outcome.judge(result, 4.0, 0.05, sim=False)
    assert result["outcome"] == "incomplete" and "plant starved for" in result["error"]
    assert "machine overloaded" in result["error"] and "vehicle" not in result["error"]
