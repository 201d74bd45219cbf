"""The nodes one at a time, as processes over DDS on loopback, driven by a test-side node.

- bad input to the controller (NaN/Inf state, stale state, empty / one-pose / past path) gives a
  diagnostic ERROR and the safe command, never a crash or a NaN; an out-of-order state is dropped
  (WARN, no command);
- q_diag / r_diag change at run time through /controller/set_parameters; bad values are refused
  with the dataclass's reason; read-only parameters stay;
- lock-step: no command until a reference window covers the horizon, a re-sent state gets the
  same command;
- every node's UDP sockets are on 127.0.0.1; SIGINT and SIGTERM end each node with exit 0;
- bad configuration: non-zero exit and one clear log line.
"""
import json
import math
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import domains
from waits import patient

rclpy = pytest.importorskip("rclpy")
from ros_support import SpinningNode  # noqa: E402

from lpv_mpc_av import procs  # noqa: E402
from av_foundation.msg_math import NS_PER_S  # noqa: E402
from av_foundation.params import THESIS_WEIGHTS  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

LIB = os.path.join(sys.prefix, "lib", "lpv_mpc_av")


def domain(offset: int) -> int:
    """A test-local ROS domain (test/domains.py: offsets 1-9)."""
    return domains.domain(offset)


def wait_for(pred, timeout=5.0, period=0.02):
    end = time.monotonic() + patient(timeout)
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(period)
    return pred()


class Probe(SpinningNode):
    """Test-side node: publishes states and paths to the controller, collects its output."""

    def __init__(self, domain_id: int, ns: str = ""):
        self.ns = ns  # the controller's namespace ("" or "/car1")
        super().__init__("probe", domain_id, period=0.05)

    def setup(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry, Path
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from av_foundation.ros import conv as C
        self.C = C
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        from rosgraph_msgs.msg import Clock
        ns = self.ns
        self.topic = {k: ns + "/" + getattr(C, k).lstrip("/") for k in ("STATE", "REFERENCE", "COMMAND")}
        self.topic["DEBUG"] = ns + "/controller/debug"
        self.state_pub = self.node.create_publisher(Odometry, self.topic["STATE"], deep)
        self.path_pub = self.node.create_publisher(Path, self.topic["REFERENCE"], latched)
        self.clock_pub = self.node.create_publisher(Clock, "/clock", QoSProfile(depth=1))
        self.lock = threading.Lock()
        self.commands = []   # (stamp_ns, [delta, a], positions as sent)
        self.diags = []      # per-step figures on controller/debug: (level, message, values)
        self.statuses = []   # /diagnostics: (name, level, message, values)
        self.command_sub = self.node.create_subscription(JointState, self.topic["COMMAND"], self._on_command, deep)
        self.node.create_subscription(DiagnosticArray, self.topic["DEBUG"], self._on_diag, deep)
        self.status_sub = self.node.create_subscription(DiagnosticArray, C.DIAGNOSTICS, self._on_status, deep)

    def _on_command(self, m):
        with self.lock:
            self.commands.append((self.C.stamp_ns(m.header.stamp), list(m.position), list(m.name)))

    def _on_diag(self, m):
        with self.lock:
            self.diags.extend(self.C.diagnostic_values(m))

    def _on_status(self, m):
        with self.lock:
            for st, (lvl, msg, vals) in zip(m.status, self.C.diagnostic_values(m)):
                self.statuses.append((st.name, lvl, msg, vals))

    def status_with(self, text, level=None, timeout=5.0):
        """The first /diagnostics status whose message contains ``text`` (and has ``level``)."""
        def find():
            with self.lock:
                return next((s for s in self.statuses if text in s[2] and (level is None or s[1] == level)), None)
        return wait_for(find, timeout)

    def publish_clock(self, t_ns, subscribers=1):
        """/clock (a controller under use_sim_time subscribes twice until its first clock)."""
        wait_for(lambda: self.clock_pub.get_subscription_count() >= subscribers, 10.0)
        for _ in range(3):  # best effort: a message sent while the reader still matches may be lost
            self.clock_pub.publish(self.C.clock_msg(t_ns))
            time.sleep(0.05)

    def connected(self) -> bool:
        # matched, not only discovered: a command sent before the reader matches is lost
        # (and /diagnostics: a one-off status, e.g. an ERROR event, is lost to a reader not yet matched)
        return (self.state_pub.get_subscription_count() >= 1 and self.path_pub.get_subscription_count() >= 1
                and self.command_sub.get_publisher_count() >= 1 and self.status_sub.get_publisher_count() >= 1)

    def publish_state(self, t_ns, x, frame_id="map"):
        self.state_pub.publish(self.C.state_msg(t_ns, x, frame_id))

    def publish_path(self, t_ns, x, y, yaw, frame_id="map"):
        self.path_pub.publish(self.C.path_msg(np.asarray(t_ns, dtype=np.int64), x, y, yaw, frame_id))

    def answer(self, t_ns, timeout=3.0):
        """(command positions, (level, message, values)) answering the state stamped t_ns."""
        def find():
            with self.lock:
                cmd = next((c for c in self.commands if c[0] == t_ns), None)
                diag = next((d for d in self.diags if d[2].get("state_stamp_ns") == str(t_ns)), None)
            return (cmd, diag) if cmd and diag else None
        got = wait_for(find, timeout)
        assert got, f"no command + diagnostic for the state stamped {t_ns}"
        return got

    def call(self, srv_type, name, request, timeout=5.0):
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        fut = client.call_async(request)
        assert wait_for(fut.done, timeout), f"no answer from {name}"
        self.node.destroy_client(client)
        return fut.result()

    def set_params(self, **values):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        return self.call(SetParameters, f"{self.ns}/controller/set_parameters", req).results

    def get_params(self, *names):
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        res = self.call(GetParameters, f"{self.ns}/controller/get_parameters", GetParameters.Request(names=list(names)))
        out = []
        for v in res.values:
            py = parameter_value_to_python(v)
            out.append(list(py) if not isinstance(py, (int, float, str, bool)) else py)
        return out



def start_node(name, args, dom, log_dir, timeout_s=120.0, launcher=True):
    exe = os.path.join(LIB, name)
    module = {"plant": "av_plant_sim.node", "reference": "reference_publisher.node",
              "controller": "lpv_mpc_controller.node"}[name]
    cmd = [exe] if launcher and os.access(exe, os.X_OK) else procs.python_module_cmd(module)
    return procs.start(name, cmd + ["--ros-args", *args], env=procs.ros_env(dom), log_dir=log_dir,
                       timeout_s=timeout_s)


V = 10.0  # m/s along +X


def straight_path(t0_ns, t1_ns, spacing_ns=50_000_000, origin_ns=None):
    origin_ns = t0_ns if origin_ns is None else origin_ns
    t = np.arange(t0_ns, t1_ns + 1, spacing_ns, dtype=np.int64)
    x = V * (t - origin_ns) / NS_PER_S
    return t, x, np.zeros_like(x), np.zeros_like(x)


def on_path_state(t_ns, origin_ns):
    return [V, 0.0, 0.0, 0.0, V * (t_ns - origin_ns) / NS_PER_S, 0.0]


@pytest.fixture(scope="module")
def realtime_controller(tmp_path_factory):
    dom = domain(1)
    logs = tmp_path_factory.mktemp("controller_rt")
    ctl = start_node("controller", ["-p", "mode:=realtime", "-p", "state_timeout:=0.5", "-p", "horizon:=10",
                                    "-p", "control_horizon:=10"], dom, logs)
    probe = Probe(dom)
    try:
        assert wait_for(probe.connected, 20.0), "the controller did not appear:\n" + ctl.log_text()
        yield ctl, probe
    finally:
        probe.close()
        code = ctl.stop()
        text = ctl.log_text()
        assert code == 0, text
        assert "Traceback" not in text, text


def test_bad_input_gives_diagnostic_and_safe_command(realtime_controller):
    ctl, probe = realtime_controller
    origin = time.time_ns()
    path = straight_path(origin - NS_PER_S, origin + 60 * NS_PER_S, origin_ns=origin)
    probe.publish_path(*path)
    time.sleep(0.3)

    def fresh():
        return time.time_ns()

    # 1. a good state: the MPC answers, OK
    t = fresh()
    probe.publish_state(t, on_path_state(t, origin))
    pos, (level, msg, values) = probe.answer(t)
    assert level == 0, msg
    assert values["qp_status"] != "none"

    cases = []
    # 2. NaN and Inf fields
    for field, bad in ((0, math.nan), (5, math.inf), (3, -math.inf), ("qz", math.nan)):
        time.sleep(0.06)
        t = fresh()
        x = on_path_state(t, origin)
        if field == "qz":  # a quaternion that is not one: written into the message directly
            m = probe.C.state_msg(t, x)
            m.pose.pose.orientation.z = bad
            probe.state_pub.publish(m)
        else:
            x[field] = bad
            probe.publish_state(t, x)
        cases.append((t, 2, "not finite"))
        probe.answer(t)
    # 3. a state older than the timeout (but newer than the latest one: the ordering rule passes)
    time.sleep(0.06)
    t_good = fresh()
    probe.publish_state(t_good, on_path_state(t_good, origin))
    probe.answer(t_good)
    time.sleep(1.0)
    t = t_good + 1_000_000  # ~1 s old when it arrives; state_timeout is 0.5 s
    probe.publish_state(t, on_path_state(t, origin))
    cases.append((t, 2, "old"))
    probe.answer(t)
    # 4. out-of-order: a state stamped before the latest one is dropped (WARN, counted, no command)
    time.sleep(0.06)
    t_good = fresh()
    probe.publish_state(t_good, on_path_state(t_good, origin))
    probe.answer(t_good)
    t_old = t_good - 100_000_000
    probe.publish_state(t_old, on_path_state(t_old, origin))
    st = probe.status_with(f"{t_old / NS_PER_S:.3f} s is older than the latest", level=1)
    assert st, probe.statuses[-5:]
    assert int(st[3]["out_of_order"]) >= 1
    # 5. unusable paths: empty, one pose, entirely in the past
    now = fresh()
    for pth, reason in ((straight_path(now, now - 1), "at least 2 poses"),
                        (straight_path(now, now, origin_ns=origin), "at least 2 poses"),
                        (straight_path(now - 5 * NS_PER_S, now - 3 * NS_PER_S, origin_ns=origin), "in the past")):
        probe.publish_path(*pth)
        time.sleep(0.3)
        t = fresh()
        probe.publish_state(t, on_path_state(t, origin))
        cases.append((t, 2, reason))
        probe.answer(t)
    # 6. a good path again: back to OK
    probe.publish_path(*path)
    time.sleep(0.3)
    t = fresh()
    probe.publish_state(t, on_path_state(t, origin))
    pos, (level, msg, _v) = probe.answer(t)
    assert level in (0, 1), msg

    for t, want_level, reason in cases:
        (stamp, u, names), (level, msg, values) = probe.answer(t)
        assert level == want_level, (reason, msg)
        assert reason in msg, (reason, msg)
        assert values["qp_status"] == "none"  # the safe command, not the MPC
        assert names == ["steering_angle", "acceleration"]
        assert all(math.isfinite(v) for v in u)
        assert abs(u[0]) <= math.pi / 6 + 1e-12
    with probe.lock:
        assert all(all(math.isfinite(v) for v in c[1]) for c in probe.commands), "a NaN went on the wire"
    assert ctl.popen.poll() is None, "the controller died:\n" + ctl.log_text()
    assert int(values["safe_count"]) >= len(cases)
    with probe.lock:
        assert not [c for c in probe.commands if c[0] == t_old], "an out-of-order state was answered"


def test_weights_change_at_run_time(realtime_controller):
    ctl, probe = realtime_controller
    q_new = [40.0, 0.1, 1.0, 0.01, 50.0, 30.0]
    (res,) = probe.set_params(q_diag=q_new)
    assert res.successful, res.reason
    assert probe.get_params("q_diag") == [q_new]
    (res,) = probe.set_params(r_diag=[0.5, 1.0])
    assert res.successful, res.reason
    # refused with the dataclass's reason; the old value stays
    (res,) = probe.set_params(q_diag=[1.0, 2.0, 3.0])
    assert not res.successful and "q_diag needs 6 values" in res.reason
    (res,) = probe.set_params(q_diag=[-1.0, 0.1, 1.0, 0.01, 50.0, 30.0])
    assert not res.successful and "q_diag[Vx]" in res.reason and "outside" in res.reason
    (res,) = probe.set_params(r_diag=[0.5, math.nan])
    assert not res.successful and "r_diag[a]" in res.reason
    (res,) = probe.set_params(q_diag=[0.0] * 6)
    assert not res.successful and "at least one positive" in res.reason
    assert probe.get_params("q_diag", "r_diag") == [q_new, [0.5, 1.0]]
    # read-only and ranged parameters
    (res,) = probe.set_params(ts=0.1)
    assert not res.successful and "read-only" in res.reason
    (res,) = probe.set_params(horizon=20)
    assert not res.successful and "read-only" in res.reason
    (res,) = probe.set_params(state_timeout=-1.0)
    assert not res.successful
    assert probe.get_params("ts", "horizon") == [0.05, 10]
    assert "weights changed" in ctl.log_text()
    assert "refused weights" in ctl.log_text()


def test_lockstep_waits_for_a_covering_reference(tmp_path):
    dom = domain(2)
    ctl = start_node("controller", ["-p", "mode:=lockstep", "-p", "use_sim_time:=true", "-p", "horizon:=10",
                                    "-p", "control_horizon:=10", "-p", "lockstep_wait:=60.0"], dom, tmp_path)
    probe = Probe(dom)
    try:
        assert wait_for(probe.connected, 20.0), ctl.log_text()
        origin = 0
        t = 5 * NS_PER_S
        # covers [t, t + 0.2 s] only: the horizon needs t + 11 Ts = t + 0.55 s
        probe.publish_path(*straight_path(t - NS_PER_S, t + 200_000_000, origin_ns=origin))
        probe.publish_clock(t, subscribers=2)
        time.sleep(0.3)
        probe.publish_state(t, on_path_state(t, origin))
        time.sleep(1.5)
        with probe.lock:
            assert not probe.commands, "a lock-step command was computed from a path short of the horizon"
        # the wait is reported: WARN naming what is missing
        assert probe.status_with("no command yet: waiting for a reference covering", level=1), probe.statuses[-3:]
        probe.publish_path(*straight_path(t - NS_PER_S, t + 4 * NS_PER_S, origin_ns=origin))
        (stamp, u, _n), (level, msg, _v) = probe.answer(t, timeout=5.0)
        assert level == 0, msg
        # the plant re-sending the same state gets the same command, not a new step
        probe.publish_state(t, on_path_state(t, origin))
        assert wait_for(lambda: len([c for c in probe.commands if c[0] == t]) >= 2, 3.0)
        with probe.lock:
            same = [c[1] for c in probe.commands if c[0] == t]
            steps = [d for d in probe.diags if d[2].get("state_stamp_ns") == str(t)]
        assert same[0] == same[1] and len(steps) == 1
    finally:
        probe.close()
        assert ctl.stop() == 0, ctl.log_text()


def test_topics_are_remappable(tmp_path):
    dom = domain(6)
    ctl = start_node("controller", ["-p", "horizon:=10", "-p", "control_horizon:=10",
                                    "-r", "/control/command:=/remapped/command", "-r", "/vehicle/state:=/remapped/state"],
                     dom, tmp_path)
    probe = Probe(dom)
    try:
        names = lambda: {n for n, _t in probe.node.get_topic_names_and_types()}  # noqa: E731
        assert wait_for(lambda: {"/remapped/command", "/remapped/state"} <= names(), 20.0), (names(), ctl.log_text())
        assert probe.node.count_publishers("/control/command") == 0
        assert probe.node.count_subscribers("/vehicle/state") == 0
    finally:
        probe.close()
        assert ctl.stop() == 0, ctl.log_text()


def test_nodes_stay_on_loopback_and_stop_cleanly(tmp_path):
    """The three installed launchers in a lock-step run: UDP only on 127.0.0.1; SIGINT and
    SIGTERM both end a node with exit 0 and no traceback."""
    dom = domain(3)
    common = ["-p", "scenario:=ramp", "-p", "mode:=lockstep"]
    ref = start_node("reference", common, dom, tmp_path)
    ctl = start_node("controller", ["-p", "mode:=lockstep", "-p", "horizon:=10", "-p", "control_horizon:=10"],
                     dom, tmp_path)
    plant = start_node("plant", common + ["-p", "duration:=5000.0"], dom, tmp_path)
    nodes = [ref, ctl, plant]
    try:
        assert wait_for(lambda: "controller found" in plant.log_text(), 30.0), plant.log_text()
        time.sleep(1.0)
        assert all(p.popen.poll() is None for p in nodes), [p.log_text() for p in nodes]
        pids = [p.pid for p in nodes]
        bad = procs.udp_sockets_outside_loopback(pids)
        assert bad == [], bad
        ss = subprocess.run(["ss", "-uanp"], capture_output=True, text=True, timeout=10).stdout
        for p in nodes:
            assert f"pid={p.pid}," in ss, f"{p.name} has no UDP socket at all"
    finally:
        codes = {}
        for p, sig in ((plant, "SIGTERM"), (ctl, "SIGINT"), (ref, "SIGTERM")):
            if sig == "SIGTERM" and p.popen.poll() is None:
                p.popen.terminate()
                try:
                    p.popen.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    pass
            codes[p.name] = p.stop()
    for p in nodes:
        text = p.log_text()
        assert codes[p.name] == 0, (p.name, text)
        assert "Traceback" not in text, text
    assert "SIGTERM: shutting down" in plant.log_text()
    assert "SIGINT: shutting down" in ctl.log_text()
    # the plant stopped by a signal still leaves no half-written trajectory behind (none asked for)


BAD_CONFIGS = [
    ("reference", ["-p", "scenario:=nowhere"], "unknown scenario 'nowhere'"),
    ("plant", ["-p", "scenario:=nowhere"], "unknown scenario 'nowhere'"),
    ("controller", ["-p", "horizon:=5", "-p", "control_horizon:=10"], "control_horizon (10) must not exceed horizon (5)"),
    ("controller", ["-p", "ts:=5.0"], "parameter ts"),
    ("controller", ["-p", "formulation:=fuzzy"], "formulation = 'fuzzy' is not one of"),
    ("controller", ["-p", "q_diag:=[1.0, 2.0]"], "q_diag needs 6 values"),
    ("plant", ["-p", "initial_state:=[1.0, 2.0]"], "initial_state needs 6"),
    ("plant", ["-p", "mode:=fast"], "mode = 'fast' is not one of"),
    ("plant", ["-p", "mass:=-5.0"], "parameter mass"),
    ("plant", ["-p", "start_time_ns:=5"], "start_time_ns is for lockstep"),
    ("reference", ["-p", "mode:=fast"], "mode = 'fast' is not one of"),
]


def test_bad_configuration_exits_nonzero_with_a_clear_line(tmp_path):
    dom = domain(4)
    started = [(start_node(name, args, dom, tmp_path / str(i), timeout_s=60.0), want)
               for i, (name, args, want) in enumerate(BAD_CONFIGS)]
    for p, want in started:
        code = p.wait(timeout=60.0)
        text = p.log_text()
        assert code == 2, (p.name, code, text)
        assert "bad configuration" in text and want in text, text
        assert "Traceback" not in text, text


def test_lpv_mpc_run_refuses_an_unknown_scenario(tmp_path):
    r = subprocess.run([sys.executable, "-m", "lpv_mpc_av.cli", "run", "--scenario", "nowhere", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=60, env=procs.ros_env(domain(5)))
    assert r.returncode == 2
    assert "unknown scenario 'nowhere'" in r.stderr


def test_lpv_mpc_run_cli(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "lpv_mpc_av.cli", "run", "--scenario", "parabola", "--controller", "lpv",
                        "--duration", "3", "--out", str(out), "--domain-id", str(domain(7))],
                       capture_output=True, text=True, timeout=120, env=procs.ros_env(domain(7)))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "lpv-mpc run: parabola / lpv / lockstep: ok" in r.stdout
    assert f"outputs: {out}" in r.stdout and "logs:" in r.stdout
    for name in ("summary.json", "trajectory.csv", "controller.json", "params/controller.yaml",
                 "logs/plant.log", "logs/reference.log", "logs/controller.log"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] and summary["exit_codes"] == {"reference": 0, "controller": 0, "plant": 0}
    assert summary["controller_config"]["q_diag"] == list(THESIS_WEIGHTS["parabola"].q)  # thesis preset
    assert summary["controller_config"]["horizon"] == 10  # --preset auto: thesis for a thesis scenario, as sim


def test_bag_without_recorder_fails_clearly(tmp_path, monkeypatch):
    from lpv_mpc_av import ros_run
    monkeypatch.setattr(ros_run, "recorder_available", lambda: False)
    with pytest.raises(ros_run.RunError, match="--bag needs the recorder node"):
        ros_run.run_closed_loop("ramp", "lpv", "lockstep", 1.0, tmp_path, bag_dir=tmp_path / "bag",
                                domain_id=domain(8))
