"""An untimed path from another planner through the real controller node (docs/paths.md).

The test publishes a figure-eight as an untimed nav_msgs/Path (X, Y only: every pose stamped
zero, as Nav2's planners publish), re-sent every half second as a planner would, to a controller
process in lock-step with the plant process (whose CSV scenario of the same X, Y gives the start);
there is no reference node. The run must equal the ROS-free closed loop (lpv_mpc_av.sim.simulate
on the same CSV) to 1e-9 and track within 0.3 m cross-track.

QoS: the path is published with the default QoS (reliable, volatile, depth 10) when the
controller's /reference/path subscription is volatile; while it asks for transient local (the
current node), a volatile publisher would not match it, so the test then publishes latched.
"""
import json
import threading
import time

import numpy as np
import pytest

import domains

rclpy = pytest.importorskip("rclpy")
from ros_support import SpinningNode  # noqa: E402

from path_shapes import lemniscate  # noqa: E402

from av_plant_sim.node import read_trajectory  # noqa: E402
from av_foundation import params as P  # noqa: E402
from lpv_mpc_av import procs  # noqa: E402
from lpv_mpc_av.metrics import cross_track  # noqa: E402
from lpv_mpc_av.sim import simulate  # noqa: E402
from av_foundation.references import make_reference  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]


def domain(offset: int) -> int:
    """A test-local ROS domain from the suite's block (test/domains.py: offsets 30-39, shared by
    the files that run one after another)."""
    return domains.domain(30 + offset % 10)


class PathPublisher(SpinningNode):
    """Publishes one untimed path on /reference/path, again every ``period`` wall seconds."""

    def __init__(self, domain_id: int, x, y):
        self.x, self.y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        super().__init__("planner", domain_id, period=0.05)

    def setup(self):
        from nav_msgs.msg import Path
        from av_foundation.ros import conv as C
        self.C = C
        self.Path = Path
        self.pub = None
        self.sent = 0
        self.qos_kind = None
        self.lock = threading.Lock()

    def controller_durability(self):
        from rclpy.qos import DurabilityPolicy
        infos = self.node.get_subscriptions_info_by_topic(self.C.REFERENCE)
        if not infos:
            return None
        return infos[0].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL

    def make_publisher(self, latched: bool):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        if latched:
            qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.qos_kind = "transient local (the controller's subscription asks for it)"
        else:
            qos = 10  # rclpy's default QoS: reliable, volatile, keep last 10
            self.qos_kind = "default"
        self.pub = self.node.create_publisher(self.Path, self.C.REFERENCE, qos)
        self.node.create_timer(0.5, self.publish)

    def publish(self):
        yaw = np.zeros_like(self.x)  # planners often leave the orientation as the identity
        msg = self.C.path_msg(np.zeros(self.x.shape[0], dtype=np.int64), self.x, self.y, yaw)
        self.pub.publish(msg)
        with self.lock:
            self.sent += 1


def start(name, module, args, dom, log_dir, timeout_s):
    return procs.start(name, procs.python_module_cmd(module, "--ros-args", *args), env=procs.ros_env(dom),
                       log_dir=log_dir, timeout_s=timeout_s)


def test_untimed_figure_eight_through_the_controller_node(tmp_path):
    x, y, dense = lemniscate(a=60.0, spacing=1.0)
    csv = tmp_path / "figure_eight.csv"
    csv.write_text("X,Y\n" + "\n".join(f"{float(a)!r},{float(b)!r}" for a, b in zip(x, y)) + "\n")
    ref = make_reference(str(csv))
    assert ref.untimed and np.array_equal(ref.x, x) and np.array_equal(ref.y, y)
    dom = domain(0)
    logs = tmp_path / "logs"
    summary = tmp_path / "controller.json"
    traj = tmp_path / "trajectory.csv"
    params = str(P.config_path("controller.yaml"))
    ctl = start("controller", "lpv_mpc_controller.node",
                ["--params-file", params, "-p", "mode:=lockstep", "-p", f"summary_json:={summary}"], dom, logs, 400)
    planner = None
    plant = None
    try:
        planner = PathPublisher(dom, x, y)
        end = time.monotonic() + 60
        latched = None
        while latched is None and time.monotonic() < end and ctl.poll() is None:
            latched = planner.controller_durability()
            time.sleep(0.1)
        assert latched is not None, "the controller's /reference/path subscription did not appear:\n" + ctl.log_text()
        planner.make_publisher(latched)
        while planner.pub.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.05)
        assert planner.pub.get_subscription_count() >= 1
        while planner.sent < 2 and time.monotonic() < end:  # a path sent after the match
            time.sleep(0.05)
        plant = start("plant", "av_plant_sim.node",
                      ["-p", f"scenario:={csv}", "-p", "mode:=lockstep", "-p", f"trajectory_csv:={traj}"],
                      dom, logs, 400)
        code = plant.wait(timeout=350)
        assert code == 0, plant.log_text()
    finally:
        if plant is not None:
            plant.stop()
        code_ctl = ctl.stop()
        if planner is not None:
            planner.close()
    assert code_ctl == 0, ctl.log_text()
    assert "Traceback" not in ctl.log_text(), ctl.log_text()
    print(f"published with {planner.qos_kind} QoS, {planner.sent} times")
    t_ns, states, inputs, aborted = read_trajectory(traj)
    assert not aborted
    s = json.loads(summary.read_text())
    assert s["error"] == 0 and s["safe"] == 0 and s["wait_timeouts"] == 0, s
    # the same numbers as the ROS-free loop on the same CSV
    sim = simulate(make_reference(str(csv)), P.default_controller_config())
    assert states.shape == sim.states.shape
    err_x = float(np.max(np.abs(states - sim.states)))
    err_u = float(np.max(np.abs(inputs - sim.inputs)))
    ct = cross_track(states[:, 4:6], dense)
    print(f"untimed figure-eight through the nodes: {len(inputs)} steps, cross-track max {ct.max():.3f} m, "
          f"rms {np.sqrt(np.mean(ct ** 2)):.3f} m, Vx max {states[:, 0].max():.2f} m/s; max |state - simulate| "
          f"{err_x:.3g}, |input - simulate| {err_u:.3g}; {s['qp_failures']} QP failures, {s['warn']} WARN steps")
    assert err_x <= 1e-9 and err_u <= 1e-9
    assert ct.max() < 0.3
    assert states[:, 0].max() <= P.PathSettings().target_speed + 0.1
