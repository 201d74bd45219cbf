"""The command types over DDS (``command_type``: ackermann, autoware), with real node processes.

- a lock-step controller fed by a test-side node: each AckermannDriveStamped / Control it
  publishes carries, in float32, exactly what the same ControllerCore computes in this process
  for the same messages (steering angle, the plan's steering rate, the planned Vx at the next
  step, the net acceleration dVx/dt of the vehicle model, jerk 0; stamps = the answered state's);
- a real-time controller stamps Control as Autoware does: the node clock when it publishes;
- closed loops with the type on both ends (controller and plant; the plant converts the net
  acceleration back to its model input at its own state) equal ``simulate()`` up to the float32
  rounding of the command fields; the recorder records every command with its type;
- a missing message package: the node exits 2 with one log line naming the package.
"""
import os
import threading
import time

import numpy as np
import pytest

import domains
from waits import patient
import yaml

rclpy = pytest.importorskip("rclpy")
# the interface packages are built into the Kilted venv (make venv: lpv_mpc_av.tools.build_interfaces);
# the Jazzy venv of `make test` does not build them (the Kilted build wheels do not fit Jazzy)
pytest.importorskip("ackermann_msgs.msg", reason="ackermann_msgs is not built into this venv")
pytest.importorskip("autoware_control_msgs.msg", reason="autoware_control_msgs is not built into this venv")
from ros_support import SpinningNode  # noqa: E402

from av_plant_sim.node import read_trajectory  # noqa: E402
from av_plant_sim.vehicle import Plant  # noqa: E402
from av_foundation.ros import commands as K  # noqa: E402
from av_foundation import params as P  # noqa: E402
from lpv_mpc_av import procs  # noqa: E402
from av_foundation.ros import conv as C  # noqa: E402
from av_foundation.msg_math import NS_PER_S  # noqa: E402
from lpv_mpc_av.ros_run import controller_params, run_closed_loop  # noqa: E402
from lpv_mpc_av.sim import simulate  # noqa: E402
from lpv_mpc_controller.core import ControllerCore  # noqa: E402
from av_foundation.references import make_reference  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

TYPES = (K.ACKERMANN, K.AUTOWARE)
BUILD_HINT = "build it with: python -m lpv_mpc_av.tools.build_interfaces <venv> (make venv does)"


def domain(offset: int) -> int:
    """A test-local ROS domain from the suite's block (test/domains.py: offsets 30-39, shared by
    the files that run one after another)."""
    return domains.domain(30 + offset % 10)


def wait_for(pred, timeout=5.0, period=0.02):
    end = time.monotonic() + patient(timeout)
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(period)
    return pred()


def f32(v) -> float:
    return float(np.float32(v))


@pytest.fixture(scope="module", autouse=True)
def message_packages():
    for t in TYPES:
        try:
            K.message_class(t)
        except Exception as exc:  # noqa: BLE001 - the reason is the message
            pytest.fail(f"{exc}; {BUILD_HINT}")


class CommandProbe(SpinningNode):
    """Test-side node: publishes states and a path, collects commands of one type."""

    def __init__(self, domain_id: int, command_type: str):
        self.command_type = command_type
        super().__init__("command_probe", domain_id, period=0.02)

    def setup(self):
        from nav_msgs.msg import Odometry, Path
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.state_pub = self.node.create_publisher(Odometry, C.STATE, deep)
        self.path_pub = self.node.create_publisher(Path, C.REFERENCE, latched)
        from rosgraph_msgs.msg import Clock
        self.clock_pub = self.node.create_publisher(Clock, "/clock", QoSProfile(depth=1))
        self.lock = threading.Lock()
        self.received = []   # (receive time ns, message)
        self.command_sub = self.node.create_subscription(K.message_class(self.command_type), C.COMMAND,
                                                         self._on_command, deep)

    def _on_command(self, m):
        with self.lock:
            self.received.append((time.time_ns(), m))

    def publish_clock(self, t_ns: int) -> None:
        """/clock = t_ns: a lock-step controller holds the states stamped after its clock (docs/controller_node.md)."""
        self.clock_pub.publish(C.clock_msg(t_ns))

    def connected(self) -> bool:
        """Every endpoint matched (not only discovered in the graph: a command sent before the
        reader matches the controller's writer is lost, and each step here waits for its answer)."""
        return (self.state_pub.get_subscription_count() >= 1 and self.path_pub.get_subscription_count() >= 1
                and self.command_sub.get_publisher_count() >= 1)

    def stamp_of(self, m) -> int:
        return C.stamp_ns(m.header.stamp if self.command_type == K.ACKERMANN else m.stamp)

    def answer(self, t_ns, timeout=20.0, resend=None):
        """The command stamped t_ns. ``resend`` is called every half second until it comes: a
        message sent once can be lost to a reader that has not matched its writer yet (DDS
        discovery is not symmetric), and a lock-step controller then waits for it forever."""
        def find():
            with self.lock:
                return next(((r, m) for r, m in self.received if self.stamp_of(m) == t_ns), None)
        got = None
        end = time.monotonic() + patient(timeout)
        while got is None and time.monotonic() < end:
            got = wait_for(find, 0.5 / patient(1.0))
            if got is None and resend is not None:
                resend()
        assert got, f"no {self.command_type} command stamped {t_ns} (got {len(self.received)} commands)"
        return got


def start_controller(dom, log_dir, params: dict, env_extra=None, name="controller"):
    f = log_dir / f"{name}.yaml"
    f.write_text(yaml.safe_dump({"controller": {"ros__parameters": params}}))
    cmd = procs.python_module_cmd("lpv_mpc_controller.node", "--ros-args", "--params-file", str(f))
    return procs.start(name, cmd, env=procs.ros_env(dom, env_extra), log_dir=log_dir, timeout_s=180.0)


CFG = P.ControllerConfig(weights=P.THESIS_WEIGHTS["parabola"],
                         mpc=P.MPCSettings(ts=0.05, horizon=10, control_horizon=10))
STEPS = 12


def _check_ackermann(m, pc):
    d = m.drive
    assert C.stamp_ns(m.header.stamp) == pc.t_ns and m.header.frame_id == "base_link"
    assert d.steering_angle == f32(pc.delta)
    assert d.steering_angle_velocity == f32(pc.delta_rate)
    assert d.speed == f32(pc.speed)
    assert d.acceleration == f32(pc.accel)
    assert d.jerk == 0.0


def _check_autoware(m, pc):
    lat, lon = m.lateral, m.longitudinal
    for part in (m, lat, lon):   # lock-step: "now" is the answered state's time
        assert C.stamp_ns(part.stamp) == pc.t_ns
        assert C.stamp_ns(part.control_time) == 0
    assert lat.steering_tire_angle == f32(pc.delta)
    assert lat.steering_tire_rotation_rate == f32(pc.delta_rate)
    assert lat.is_defined_steering_tire_rotation_rate
    assert lon.velocity == f32(pc.speed)
    assert lon.acceleration == f32(pc.accel)
    assert lon.jerk == 0.0 and lon.is_defined_acceleration and not lon.is_defined_jerk


@pytest.mark.parametrize("command_type", TYPES)
def test_lockstep_controller_sends_the_planned_values(tmp_path, command_type):
    dom = domain(TYPES.index(command_type))
    params = controller_params(CFG)
    params.update({"mode": "lockstep", "command_type": command_type, "lockstep_wait": 60.0})
    ctl = start_controller(dom, tmp_path, params)
    probe = CommandProbe(dom, command_type)
    try:
        assert wait_for(probe.connected, 60.0), "the controller did not appear:\n" + ctl.log_text()
        ref = make_reference("parabola")
        ts_ns = CFG.mpc.ts_ns
        t_ns = np.arange(0, STEPS + CFG.mpc.horizon + 20, dtype=np.int64) * ts_ns
        s = ref.sample(t_ns / NS_PER_S)
        path = C.path_msg(t_ns, s.x, s.y, s.psi)
        probe.path_pub.publish(path)
        wp = C.waypoints_from_path(path)       # what the node decodes
        core = ControllerCore(CFG)              # the same core, in this process
        plant = Plant(CFG.vehicle, ref.initial_state() + np.array([0, 0, 0.02, 0, 0, 0.4]))
        rates = []
        for k in range(STEPS):
            t = k * ts_ns
            state = C.state_msg(t, plant.x)
            _t, x = C.state_from_msg(state)     # what the node reads
            cmd = core.compute(t, x, wp)
            assert not cmd.safe, cmd.message
            res = cmd.result                    # expected values straight from the plan
            veh = CFG.vehicle
            fyf = veh.cornering_front * (cmd.u[0] - (x[1] + veh.lf * x[3]) / x[0])
            accel = cmd.u[1] - veh.mu * veh.g - fyf * np.sin(cmd.u[0]) / veh.mass + x[3] * x[1]
            pc = K.PlannedCommand(t, CFG.mpc.ts, delta=cmd.u[0], accel=accel,
                                  delta_rate=(res.u_plan[1, 0] - res.u_plan[0, 0]) / CFG.mpc.ts,
                                  speed=res.x_pred[1, 0])
            def send(t=t, state=state):
                probe.publish_clock(t)
                probe.state_pub.publish(state)
            send()
            _recv, m = probe.answer(t, resend=send)
            (_check_ackermann if command_type == K.ACKERMANN else _check_autoware)(m, pc)
            rates.append(pc.delta_rate)
            plant.step(cmd.u, CFG.mpc.ts)
        # off the path the plan steers: the rate field carries a real plan, not a constant
        assert len(set(rates)) > 1 and any(r != 0.0 for r in rates)
    finally:
        probe.close()
        code = ctl.stop()
    text = ctl.log_text()
    assert code == 0, text
    assert "Traceback" not in text, text


def test_realtime_autoware_stamp_is_the_publish_time(tmp_path):
    dom = domain(5)
    params = controller_params(CFG)
    params.update({"mode": "realtime", "command_type": K.AUTOWARE, "state_timeout": 5.0})
    ctl = start_controller(dom, tmp_path, params)
    probe = CommandProbe(dom, K.AUTOWARE)
    try:
        assert wait_for(probe.connected, 60.0), "the controller did not appear:\n" + ctl.log_text()
        now = time.time_ns()
        t = now + np.arange(-20, 1200, dtype=np.int64) * CFG.mpc.ts_ns
        v = 15.0
        x = v * (t - now) / NS_PER_S
        probe.path_pub.publish(C.path_msg(t, x, np.zeros_like(x), np.zeros_like(x)))
        time.sleep(0.5)
        sent = []
        for _ in range(5):
            ts = time.time_ns()
            probe.state_pub.publish(C.state_msg(ts, [v, 0.0, 0.0, 0.0, v * (ts - now) / NS_PER_S, 0.0]))
            sent.append(ts)
            time.sleep(0.15)
        assert wait_for(lambda: len(probe.received) >= 3, 20.0), ctl.log_text()
        with probe.lock:
            got = list(probe.received)
        for recv, m in got:
            stamp = C.stamp_ns(m.stamp)
            # made after the state it answers, before it arrived here (one clock: the system's)
            assert sent[0] <= stamp <= recv
            assert C.stamp_ns(m.lateral.stamp) == stamp == C.stamp_ns(m.longitudinal.stamp)
            assert C.stamp_ns(m.control_time) == 0
            assert abs(m.longitudinal.velocity - v) < 0.5
    finally:
        probe.close()
        code = ctl.stop()
    assert code == 0, ctl.log_text()


@pytest.mark.parametrize("command_type", TYPES)
def test_closed_loop_with_the_type_on_both_ends(tmp_path, command_type):
    cfg = P.thesis_preset("parabola", "lpv")
    bag = tmp_path / "bag"
    r = run_closed_loop("parabola", cfg, "lockstep", 10.0, tmp_path, bag,
                        domain_id=domain(6 + TYPES.index(command_type)), command_type=command_type)
    assert r["ok"], r["error"]
    assert r["controller_config"]["command_type"] == command_type
    for name in ("plant", "controller"):
        assert f"command_type: {command_type}" in open(r["params_files"][name]).read()
    t_ns, states, inputs, aborted = read_trajectory(r["trajectory_csv"])
    sim = simulate(make_reference("parabola"), cfg, duration=10.0)
    assert not aborted and states.shape == sim.states.shape
    # the plant steered with the message's float32 field, and its a (from the net acceleration
    # field, converted back at its own state) is simulate()'s to float32 rounding
    assert np.array_equal(inputs[:, 0], inputs[:, 0].astype(np.float32).astype(float))
    assert not np.array_equal(inputs[:, 1], sim.inputs[:, 1])
    err_x = float(np.max(np.abs(states - sim.states)))
    err_u = float(np.max(np.abs(inputs - sim.inputs)))
    print(f"{command_type}: max |state - simulate| = {err_x:.3g}, max |input - simulate| = {err_u:.3g}")
    assert err_u <= 1e-6 and err_x <= 1e-5
    assert r["metrics"]["cross_track_max_m"] < 0.01
    s = r["controller_summary"]
    assert s["error"] == 0 and s["safe"] == 0
    # the recorder subscribed control/command with the run's type: every command is in the bag
    from lpv_mpc_av.bag.reader import read_bag
    pkg, _mod, cls, _apt = K.MESSAGE_TYPES[command_type]
    cmds = read_bag(bag, [C.COMMAND], require=(C.COMMAND,))[C.COMMAND]
    assert all(m.__msgtype__ == f"{pkg}/msg/{cls}" for _t, m in cmds)
    stamps = {C.stamp_ns(m.header.stamp if command_type == K.ACKERMANN else m.stamp) for _t, m in cmds}
    # one per step (and maybe one for the final state, which the controller also answers)
    assert set(int(v) for v in t_ns[:-1]) <= stamps <= set(int(v) for v in t_ns)


def _hide(tmp_path, package: str) -> str:
    """A directory that, first on PYTHONPATH, makes ``import <package>`` fail as if it were absent."""
    d = tmp_path / f"hide_{package}" / package
    d.mkdir(parents=True)
    (d / "__init__.py").write_text(
        f"raise ModuleNotFoundError(\"No module named '{package}'\", name='{package}')\n")
    return str(d.parent)


@pytest.mark.parametrize("node", ["controller", "plant"])
def test_missing_message_package_is_a_configuration_error(tmp_path, node):
    dom = domain(9)
    started = []
    for t in TYPES:
        pkg = K.MESSAGE_TYPES[t][0]
        extra = {"PYTHONPATH": os.pathsep.join([_hide(tmp_path, pkg)] + [p for p in os.environ.get(
            "PYTHONPATH", "").split(os.pathsep) if p])}
        module = {"controller": "lpv_mpc_controller.node", "plant": "av_plant_sim.node"}[node]
        cmd = procs.python_module_cmd(module, "--ros-args", "-p", f"command_type:={t}")
        started.append((pkg, t, procs.start(f"{node}_{t}", cmd, env=procs.ros_env(dom, extra), log_dir=tmp_path,
                                            timeout_s=120.0)))
    for pkg, t, p in started:
        code = p.wait(timeout=120.0)
        text = p.log_text()
        assert code == 2, (t, code, text)
        errors = [line for line in text.splitlines() if "bad configuration" in line]
        assert len(errors) == 1, text
        assert f"command_type {t} needs the ROS interface package {pkg}" in errors[0], text
        assert "build_interfaces" in errors[0] and "apt install" in errors[0]
        assert "Traceback" not in text, text


@pytest.mark.parametrize("command_type", TYPES)
def test_plant_reads_messages_back(command_type):
    """The plant's reader on real message objects: (delta, model input a at its state); a
    non-finite field is a ConversionError (the plant ignores the command with a warning)."""
    veh = P.VehicleParams()
    x = np.array([12.0, 0.1, 0.3, 0.05, 1.0, 2.0])
    u = (0.02, 0.4)
    pc = K.planned_command(7 * 10**9, u, None, x, 0.05, veh)
    cls = K.message_class(command_type)
    values = K.ackermann_fields(pc) if command_type == K.ACKERMANN else K.autoware_fields(pc, pc.t_ns)
    msg = K.build_message(cls, command_type, values)
    _cls, read = K.command_reader(command_type, veh)
    t_ns, got = read(msg, x)
    assert t_ns == 7 * 10**9
    # (in-process message objects hold the float64; the float32 rounding happens on the wire)
    assert got[0] == pytest.approx(u[0], abs=1e-8)
    assert got[1] == pytest.approx(u[1], abs=1e-9)    # the net acceleration, inverted at x
    if command_type == K.ACKERMANN:
        msg.drive.acceleration = float("nan")
    else:
        msg.lateral.steering_tire_angle = float("inf")
    with pytest.raises(C.ConversionError, match="not finite"):
        read(msg, x)
