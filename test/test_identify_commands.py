"""lpv-mpc identify reads every command type the controller publishes: bags written with the
package's own BagWriter whose /control/command is sensor_msgs/JointState, ackermann_msgs/
AckermannDriveStamped or autoware_control_msgs/Control (each filled as the controller fills it,
av_foundation.ros.commands) give the same inputs and the same identified vehicle."""
import numpy as np
import pytest

from av_foundation import params as P
from av_foundation.references import make_reference
from av_foundation.ros import commands as CMD
from lpv_mpc_av.sim import simulate

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

rclpy = pytest.importorskip("rclpy")

TRUE = P.VehicleParams(mass=1093.0, inertia_z=1791.0, cornering_front=60000.0, cornering_rear=80000.0,
                       lf=1.156, lr=1.422)
CFG = P.default_controller_config()
T0 = 1_700_000_000 * 10**9
TS_NS = CFG.mpc.ts_ns
TYPE_NAMES = {CMD.JOINT_STATE: "sensor_msgs/msg/JointState", CMD.ACKERMANN: "ackermann_msgs/msg/AckermannDriveStamped",
              CMD.AUTOWARE: "autoware_control_msgs/msg/Control"}


@pytest.fixture(scope="module")
def excite_run():
    res = simulate(make_reference("excite"), CFG, plant_vehicle=TRUE, duration=30.0)
    assert not res.aborted
    return res


def _command_bytes(command_type, t_ns, u, x):
    from rclpy.serialization import serialize_message
    if command_type == CMD.JOINT_STATE:
        from test_identify import _command_cdr  # rosbags' serializer (see there)
        return _command_cdr(t_ns, u)
    cls = pytest.importorskip(CMD.MESSAGE_TYPES[command_type][1]).__dict__[CMD.MESSAGE_TYPES[command_type][2]]
    # as the controller fills it: the net acceleration at the answered state, its own vehicle
    pc = CMD.planned_command(t_ns, u, None, x, CFG.mpc.ts, CFG.vehicle)
    fields = CMD.ackermann_fields(pc) if command_type == CMD.ACKERMANN else CMD.autoware_fields(pc, t_ns)
    return serialize_message(CMD.build_message(cls, command_type, fields))


def _write_bag(bag, run, command_type):
    from rclpy.serialization import serialize_message

    from av_foundation.ros import conv as C
    from lpv_mpc_av.bag.qos import QosProfile
    from lpv_mpc_av.bag.writer import BagWriter
    with BagWriter(bag) as w:
        w.add_topic("/vehicle/state", "nav_msgs/msg/Odometry", [QosProfile()])
        w.add_topic("/control/command", TYPE_NAMES[command_type], [QosProfile()])
        for k, x in enumerate(run.states):
            t_ns = T0 + k * TS_NS
            w.write("/vehicle/state", t_ns, serialize_message(C.state_msg(t_ns, x)))
            if k < len(run.inputs):
                w.write("/control/command", t_ns + 1000, _command_bytes(command_type, t_ns, run.inputs[k], x))


@pytest.mark.parametrize("command_type", CMD.COMMAND_TYPES)
def test_identify_reads_every_command_type(tmp_path, excite_run, command_type):
    from lpv_mpc_av.bag.reader import load_run
    from lpv_mpc_av.cli import main
    from lpv_mpc_av.identify import dataset_from_bag
    pytest.importorskip(CMD.MESSAGE_TYPES[command_type][1],  # the bag needs the message definition
                        reason=f"{CMD.MESSAGE_TYPES[command_type][0]} is not built into this venv")
    bag = tmp_path / command_type
    _write_bag(bag, excite_run, command_type)
    assert load_run(bag).command.command_type == command_type
    data = dataset_from_bag(bag, CFG.vehicle)
    n = len(excite_run.inputs)
    assert data.inputs.shape == (n, 2)
    assert np.allclose(data.inputs, excite_run.inputs, rtol=0, atol=1e-7)  # the model's input again
    if command_type != CMD.JOINT_STATE:  # the message's acceleration is not the model input
        raw = load_run(bag).command.a
        assert np.max(np.abs(raw - excite_run.inputs[:, 1])) > 0.1
    out = tmp_path / "identified.yaml"
    assert main(["identify", str(bag), "--out", str(out), "--mass", str(TRUE.mass), "--lf", str(TRUE.lf),
                 "--lr", str(TRUE.lr)]) == 0
    cfg = P.controller_config_from_params(P.load_ros_params(out, "controller"))
    assert cfg.vehicle.cornering_front == pytest.approx(TRUE.cornering_front, rel=1e-3)
    assert cfg.vehicle.cornering_rear == pytest.approx(TRUE.cornering_rear, rel=1e-3)
    assert cfg.vehicle.inertia_z == pytest.approx(TRUE.inertia_z, rel=1e-3)
