"""The controller node class in-process (no DDS traffic needed): parameters validated on set and
applied after set, use_sim_time refused in lock-step, the frame rule with path_frame, states held
until the first /clock, the lock-step queue answered in order with the newest covering path."""
import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

from av_foundation.ros import conv as C  # noqa: E402
from av_foundation.msg_math import NS_PER_S  # noqa: E402
from lpv_mpc_controller import node as N  # noqa: E402
from lpv_mpc_controller.inputs import StateIn  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

TS = 50_000_000


@pytest.fixture
def make():
    made = []

    def factory(faults=None, **overrides):
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
        base = {"horizon": 10, "control_horizon": 10}
        base.update(overrides)
        node = N.ControllerNode(ctx, None, parameter_overrides=[Parameter(k, value=v) for k, v in base.items()],
                                faults=faults)
        made.append((ctx, node))
        return node
    yield factory
    for ctx, node in made:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def path_raw(t0, t1, frame="map", origin=0):
    t = np.arange(t0, t1 + 1, TS, dtype=np.int64)
    x = 10.0 * (t - origin) / NS_PER_S
    return C.encode_path(t, x, np.zeros_like(x), np.zeros_like(x), frame)


def state(t, origin=0, frame="map"):
    return StateIn(t, np.array([10.0, 0, 0, 0, 10.0 * (t - origin) / NS_PER_S, 0]), frame, 0.0, 0.0)


def published(node):
    out = []
    node.cmd_pub.publish = lambda m: out.append(C.stamp_ns(m.header.stamp))  # count what goes out
    return out


def test_parameters_validated_on_set_applied_after(make):
    node = make()
    assert node.mode == "realtime" and node.get_parameter("use_sim_time").value is False
    (r,) = node.set_parameters([Parameter("safe_decel", value=-2.5)])
    assert r.successful and node.core.safe_decel == -2.5
    (r,) = node.set_parameters([Parameter("future_tolerance", value=1.25)])
    assert r.successful and node.inputs.future_tolerance_ns() == 1_250_000_000
    w0 = node.weights
    (r,) = node.set_parameters([Parameter("q_diag", value=[1.0, 2.0])])
    assert not r.successful and "q_diag needs 6 values" in r.reason
    assert node.weights == w0 and node.counters.weight_changes == 0
    (r,) = node.set_parameters([Parameter("r_diag", value=[0.5, 1.5])])
    assert r.successful and node.weights.r == (0.5, 1.5) and node.counters.weight_changes == 1
    # realtime: use_sim_time may change (a bag played with --clock)
    (r,) = node.set_parameters([Parameter("use_sim_time", value=True)])
    assert r.successful and node.sim_time


def test_use_sim_time_refused_in_lockstep(make):
    node = make(mode="lockstep")
    assert node.get_parameter("use_sim_time").value is True and node.sim_time
    (r,) = node.set_parameters([Parameter("use_sim_time", value=False)])
    assert not r.successful and "lockstep" in r.reason
    assert node.get_parameter("use_sim_time").value is True and node.sim_time


def test_frame_rule_with_path_frame(make):
    node = make(path_frame="map")
    wp = C.decode_path(path_raw(0, NS_PER_S))
    rule = node.stepper.frame_problem
    assert "path_frame requires 'map'" in rule("odom", (wp, "odom"))
    assert rule("map", (wp, "map")) is None
    assert "'base'" in rule("base", (wp, "map")) and "'map'" in rule("base", (wp, "map"))
    rule2 = make(state_frame="odom").stepper.frame_problem
    assert rule2("odom", (wp, "map")) is None  # the state frame is given explicitly
    assert "state_frame requires 'odom'" in rule2("map", (wp, "map"))


def test_lockstep_holds_states_until_the_first_clock_then_answers_in_order(make):
    from rclpy.serialization import serialize_message
    node = make(mode="lockstep")
    out = published(node)
    origin = 50 * NS_PER_S
    node.inputs.on_path(path_raw(origin - NS_PER_S, origin + 4 * NS_PER_S, origin=origin))
    for k in range(3):
        node.inputs.consider(state(origin + k * TS, origin))
    assert len(node.inputs.held) == 3 and not out and "/clock" in node.status.wait_reason
    node.inputs.on_first_clock(serialize_message(C.clock_msg(origin)))
    assert out == [origin, origin + TS, origin + 2 * TS]  # all three, in order
    assert node.counters.steps == 3 and node.counters.ok == 3
    assert node.summary()["steps"] == 3 and node.summary()["ok"] == 3


def test_lockstep_queue_uses_the_newest_covering_path(make):
    node = make(mode="lockstep", use_sim_time=True)
    inputs = node.inputs
    inputs.clock_seen = True
    inputs.clock_floor_ns = 10 * NS_PER_S  # as if a /clock at 10 s had arrived: no state is "in the future"
    out = published(node)
    origin = 0
    inputs.on_path(path_raw(0, 2 * NS_PER_S))
    inputs.consider(state(0))
    assert out == [0]
    # the next states arrive before any path covering them; then a path that starts later than
    # the first of them and one that covers both
    inputs.consider(state(2 * NS_PER_S))
    inputs.consider(state(2 * NS_PER_S + TS))
    assert out == [0] and len(node.policy.queue) == 2
    inputs.on_path(path_raw(2 * NS_PER_S - TS, 6 * NS_PER_S))
    assert out == [0, 2 * NS_PER_S, 2 * NS_PER_S + TS] and not node.policy.queue
    # a lagging node: two newer paths arrived before the state; the latest starts after it
    inputs.on_path(path_raw(6 * NS_PER_S - TS, 8 * NS_PER_S))
    inputs.on_path(path_raw(6 * NS_PER_S + 300_000_000, 10 * NS_PER_S))
    inputs.consider(state(6 * NS_PER_S))
    assert out[-1] == 6 * NS_PER_S and node.counters.error == 0 and node.counters.warn == 0
    # out of order and future stamps: no command, counted
    inputs.consider(state(NS_PER_S))
    assert node.counters.out_of_order == 1 and len(out) == 4
    del origin


def test_faults_come_from_the_constructor_only(make, monkeypatch):
    """An injected exception in the first step: no command (the core is restored to its
    checkpoint, so the refused probe leaves no trace), an internal error counted, the next
    state answered normally. The old environment variable injects nothing."""
    from rclpy.serialization import serialize_message
    from lpv_mpc_controller.faults import FaultInjector
    monkeypatch.setenv("LPV_MPC_CONTROLLER_FAULT", "step@*")
    assert not make().faults
    node = make(mode="lockstep", faults=FaultInjector("step@1"))
    out = published(node)
    origin = 50 * NS_PER_S
    node.inputs.on_path(path_raw(origin - NS_PER_S, origin + 4 * NS_PER_S, origin=origin))
    node.inputs.on_first_clock(serialize_message(C.clock_msg(origin)))
    u0 = node.core.u_prev.copy()
    node.inputs.consider(state(origin, origin))
    assert not out and node.counters.internal_errors == 1 and node.counters.steps == 0
    assert "internal error in the control step: InjectedFault" in node.status.wait_reason
    assert node.core.safe_count == 0 and np.array_equal(node.core.u_prev, u0) and node.policy.queue
    node.inputs.consider(state(origin, origin))  # the plant re-sends the state: it is answered now
    assert out == [origin] and node.counters.ok == 1 and not node.policy.queue


def test_future_state_does_not_move_the_latest_stamp(make):
    node = make()
    node.sim_time = False
    now = node.get_clock().now().nanoseconds
    inputs = node.inputs
    inputs.consider(state(now + 5 * NS_PER_S))
    assert node.counters.future_states == 1 and inputs.latest_stamp is None and node.policy.latest is None
    inputs.first_state_wall, node.counters.states = 0.0, 1  # as on_state records it
    assert "all refused" in inputs.missing(node.state_topic, node.path_topic)
    inputs.consider(state(now))
    assert inputs.latest_stamp == now and node.policy.latest.t_ns == now


def test_discretisation_parameter_reaches_the_mpc(make):
    """``discretisation`` (config/controller.yaml, read-only) is declared from MPCSettings and
    reaches the controller's MPC; a value not among its choices is a configuration error."""
    from av_foundation.ros.params import ConfigError
    node = make(discretisation="rk4")
    assert node.cfg.mpc.discretisation == "rk4" and node.core.mpc.discretisation == "rk4"
    assert node.get_parameter("discretisation").value == "rk4"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    try:
        with pytest.raises(ConfigError, match="discretisation"):
            N.ControllerNode(ctx, None, parameter_overrides=[Parameter("discretisation", value="rk45")])
    finally:
        rclpy.try_shutdown(context=ctx)


def test_qp_solver_parameter_reaches_the_mpc(make):
    """``qp_solver`` (config/controller.yaml, read-only) reaches the controller's MPC: daqp builds
    the DAQP adapter; a solver not among its choices is a configuration error."""
    pytest.importorskip("daqp")
    from av_foundation.ros.params import ConfigError
    node = make(qp_solver="daqp")
    assert node.cfg.mpc.qp_solver == "daqp" and type(node.core.mpc._qp).__name__ == "DaqpSolver"
    assert node.get_parameter("qp_solver").value == "daqp"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    try:
        with pytest.raises(ConfigError, match="qp_solver"):
            N.ControllerNode(ctx, None, parameter_overrides=[Parameter("qp_solver", value="qpoases")])
    finally:
        rclpy.try_shutdown(context=ctx)
