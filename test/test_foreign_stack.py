"""The controller in a stack that is not ours (docs/your_stack.md).

Separate processes, as another team would run them:
- the plant node with a CommonRoad model (ST, parameter set 2: BMW 320i, through the
  commonroad-vehicle-models library) in the namespace /ext, publishing its odometry on /ext/odom
  instead of our vehicle/state;
- a planner stand-in of this test (not our reference node): an untimed nav_msgs/Path (every
  stamp zero, as Nav2 planners publish) with default QoS on its own topic /ext/planner/path;
- our controller with remappings only (namespace, odometry, path and command topics, the clock)
  and ``command_type: ackermann``, its commands going through this test's adapter
  (ackermann_msgs/AckermannDriveStamped -> the plant's sensor_msgs/JointState).
The controller keeps its shipped parameters: it does not know the vehicle (the thesis's SUV
model on a BMW). Lock-step time, so machine load cannot change the result; tracking must stay
within 0.5 m of the path on a double lane change and on a figure-eight at 10 m/s.
"""
import os
import sys

import numpy as np
import pytest

import domains

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("ackermann_msgs.msg", reason="ackermann_msgs is not built into this venv")
pytest.importorskip("vehiclemodels", reason="commonroad-vehicle-models is not installed")
from path_shapes import lemniscate  # noqa: E402
from ros_support import SpinningNode  # noqa: E402

from av_plant_sim.node import read_trajectory  # noqa: E402
from lpv_mpc_av import procs  # noqa: E402
from lpv_mpc_av.metrics import cross_track  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

LIB = os.path.join(sys.prefix, "lib", "lpv_mpc_av")
NS = "/ext"
TARGET_SPEED = 10.0


def double_lane_change_xy():
    """The ISO-3888-style double lane change of av_foundation.references (3.5 m offset),
    as untimed X, Y points every 0.25 m: what a route planner hands over."""
    xs = np.linspace(0.0, 200.0, 801)
    z1 = 2.4 / 25.0 * (xs - 45.0) - 1.2
    z2 = 2.4 / 21.95 * (xs - 95.0) - 1.2
    ys = 3.5 / 2 * (1 + np.tanh(z1)) - 3.5 / 2 * (1 + np.tanh(z2))
    return xs, ys, np.column_stack([xs, ys])


class Planner(SpinningNode):
    """A planner stand-in: publishes its untimed path with default QoS every half second."""

    def __init__(self, domain_id, x, y):
        self.x, self.y = x, y
        super().__init__("planner_stand_in", domain_id)

    def setup(self):
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path
        msg = Path()
        msg.header.frame_id = "map"
        yaw = np.arctan2(np.gradient(self.y), np.gradient(self.x))
        for xi, yi, th in zip(self.x, self.y, yaw):
            ps = PoseStamped()
            ps.header.frame_id = "map"          # stamps stay zero: an untimed path
            ps.pose.position.x, ps.pose.position.y = float(xi), float(yi)
            ps.pose.orientation.z, ps.pose.orientation.w = float(np.sin(th / 2)), float(np.cos(th / 2))
            msg.poses.append(ps)
        self.msg = msg
        self.pub = self.node.create_publisher(Path, NS + "/planner/path", 10)  # default QoS
        self.node.create_timer(0.5, lambda: self.pub.publish(self.msg))


class AckermannAdapter(SpinningNode):
    """The test stack's adapter: AckermannDriveStamped -> the plant's JointState (steering angle,
    acceleration), header stamp kept. The CommonRoad models take the acceleration itself, which is
    what the Ackermann message's acceleration field is (docs/commands.md)."""

    def setup(self):
        from ackermann_msgs.msg import AckermannDriveStamped
        from sensor_msgs.msg import JointState
        self.count = 0
        self.out = self.node.create_publisher(JointState, NS + "/control/command", 10)

        def relay(m):
            j = JointState()
            j.header = m.header
            j.name = ["steering_angle", "acceleration"]
            j.position = [float(m.drive.steering_angle), float(m.drive.acceleration)]
            self.out.publish(j)
            self.count += 1
        self.node.create_subscription(AckermannDriveStamped, NS + "/cmd_ackermann", relay, 10)


def launcher(name, args, dom, log_dir):
    exe = os.path.join(LIB, name)
    assert os.access(exe, os.X_OK), f"{exe} missing: run `make venv`"
    return procs.start(name, [exe, *args], env=procs.ros_env(dom), log_dir=log_dir, timeout_s=400.0)


@pytest.mark.parametrize("shape, duration, offset", [("double_lane_change", 18.0, 0), ("figure_eight", 38.0, 1)])
def test_foreign_stack_tracks_within_half_a_metre(tmp_path, shape, duration, offset):
    x, y, dense = double_lane_change_xy() if shape == "double_lane_change" else lemniscate(60.0, 1.0)
    csv = tmp_path / "path.csv"
    np.savetxt(csv, np.column_stack([x, y]), delimiter=",", header="X,Y", comments="")
    dom = domains.domain(30 + offset)
    traj = tmp_path / "trajectory.csv"
    remap_clock = ["-r", f"/clock:={NS}/clock"]
    plant = launcher("plant", ["--ros-args", "-r", f"__ns:={NS}", "-r", "vehicle/state:=odom", *remap_clock,
                               "-p", "mode:=lockstep", "-p", "plant_model:=cr-st", "-p", "plant_params:=2",
                               "-p", f"scenario:={csv}", "-p", f"speed:={TARGET_SPEED}", "-p", f"duration:={duration}",
                               "-p", "abort_error_m:=0.0", "-p", f"trajectory_csv:={traj}"], dom, tmp_path)
    planner = Planner(dom, x, y)
    adapter = AckermannAdapter("ackermann_adapter", dom)
    ctl = launcher("controller", ["--ros-args", "-r", f"__ns:={NS}", "-r", "vehicle/state:=odom",
                                  "-r", "reference/path:=planner/path", "-r", "control/command:=cmd_ackermann",
                                  *remap_clock, "-p", "mode:=lockstep", "-p", "command_type:=ackermann"],
                   dom, tmp_path)
    try:
        code = plant.wait(timeout=360)
    finally:
        procs.stop_all([ctl])
        planner.close()
        adapter.close()
        plant.stop()
    assert code == 0, plant.log_text()[-3000:] + ctl.log_text()[-3000:]
    t_ns, states, inputs, aborted = read_trajectory(traj)
    assert not aborted
    steps = int(round(duration / 0.05))
    assert len(t_ns) == steps + 1 and adapter.count >= steps
    ct = cross_track(states[:, 4:6], dense)
    assert np.max(ct) < 0.5, f"cross-track max {np.max(ct):.3f} m"
    # it drove along the path, not stood on it
    travelled = float(np.sum(np.hypot(*np.diff(states[:, 4:6], axis=0).T)))
    assert travelled > 0.5 * TARGET_SPEED * duration
    print(f"{shape}: cross-track RMS {np.sqrt(np.mean(ct ** 2)):.3f} m, max {np.max(ct):.3f} m, "
          f"Vx {states[:, 0].min():.1f}-{states[:, 0].max():.1f} m/s")
