"""In-process checks of the ROS glue: message conversions (exact numbers, the CDR path codec
against rclpy's own serialization) and parameter declaration (descriptors and ranges from the
params RANGES dicts, read-only flags, validation reasons)."""
import math
import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from av_foundation import params as P  # noqa: E402
from av_foundation.ros import conv as C  # noqa: E402
from av_foundation.ros import params as RP  # noqa: E402
from av_foundation.msg_math import measure_state, wire_yaw_array  # noqa: E402
from av_foundation.references import make_reference  # noqa: E402
from reference_publisher.sampling import sample_waypoints  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]


def test_state_round_trip_is_what_simulate_measures():
    rng = np.random.default_rng(3)
    for _ in range(200):
        x = rng.normal(size=6) * np.array([10, 1, 4, 1, 500, 500])
        t = int(rng.integers(0, 10**12))
        t2, x2 = C.state_from_msg(C.state_msg(t, x))
        assert t2 == t
        assert np.array_equal(x2, measure_state(x))


def test_command_round_trip_and_checks():
    t, u = C.command_from_msg(C.command_msg(123_456_789_012, (0.1, -0.5)))
    assert t == 123_456_789_012 and u.tolist() == [0.1, -0.5]
    m = C.command_msg(1, (0.2, 0.3))
    m.name, m.position = ["acceleration", "steering_angle"], [0.3, 0.2]
    assert C.command_from_msg(m)[1].tolist() == [0.2, 0.3]  # by name, not by position
    m.position = [math.nan, 0.2]
    with pytest.raises(C.ConversionError):
        C.command_from_msg(m)
    m.name = ["a", "b"]
    with pytest.raises(C.ConversionError):
        C.command_from_msg(m)


@pytest.mark.parametrize("frame", ["map", "", "odom_long_frame"])
@pytest.mark.parametrize("n", [0, 1, 2, 81])
def test_path_codec_matches_rclpy(frame, n):
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message, serialize_message
    rng = np.random.default_rng(n)
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 50_000_000
    x, y, yaw = rng.normal(size=n) * 100, rng.normal(size=n), rng.uniform(-4, 4, size=n)
    raw = C.encode_path(t, x, y, yaw, frame, header_ns=42)
    m = deserialize_message(raw, Path)  # rclpy reads our bytes ...
    assert m.header.frame_id == frame and C.stamp_ns(m.header.stamp) == 42 and len(m.poses) == n
    for i, ps in enumerate(m.poses):
        assert ps.header.frame_id == frame and C.stamp_ns(ps.header.stamp) == t[i]
        assert (ps.pose.position.x, ps.pose.position.y) == (x[i], y[i])
    ours = C.decode_path(serialize_message(m))  # ... and we read rclpy's bytes
    theirs = C.waypoints_from_path(m)
    for k in ("t_ns", "x", "y", "yaw"):
        assert np.array_equal(getattr(ours, k), getattr(theirs, k)), k
    with pytest.raises(C.ConversionError):
        C.decode_path(raw[: max(5, len(raw) - 9)] if n else raw[:6])


def test_reference_window_equals_the_offline_waypoints():
    """What the reference node sends and the controller reads = sample_waypoints (simulate's)."""
    from reference_publisher.node import window_times
    ref = make_reference("u_shape")
    ts = 50_000_000
    offline = sample_waypoints(ref, 0, 3000, ts)
    t = window_times(40 * 10**9 + 7, 0, ts, 81)
    s = ref.sample(t / 1e9)
    wp = C.decode_path(C.encode_path(t, s.x, s.y, s.psi))
    i0 = int(t[0] // ts)
    assert np.array_equal(wp.t_ns, offline.t_ns[i0:i0 + 81])
    assert np.array_equal(wp.x, offline.x[i0:i0 + 81]) and np.array_equal(wp.y, offline.y[i0:i0 + 81])
    assert np.array_equal(wp.yaw, offline.yaw[i0:i0 + 81])
    assert np.array_equal(wp.yaw, wire_yaw_array(s.psi))


@pytest.fixture
def make_node():
    contexts, nodes = [], []

    def factory(*overrides):
        ctx = rclpy.Context()
        args = ["node"] + (["--ros-args"] + [a for o in overrides for a in ("-p", o)] if overrides else [])
        rclpy.init(args=args, context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
        node = rclpy.create_node("controller", context=ctx)
        contexts.append(ctx)
        nodes.append(node)
        return node
    yield factory
    for n in nodes:
        n.destroy_node()
    for c in contexts:
        rclpy.try_shutdown(context=c)


def test_controller_descriptors_come_from_the_ranges(make_node):
    node = make_node()
    values = RP.declare(node, RP.controller_specs())
    assert RP.controller_config(values) == P.ControllerConfig()  # defaults = the dataclasses'
    for name, (lo, hi, desc) in {**P.MPC_RANGES, **P.CONSTRAINT_RANGES, **P.VEHICLE_RANGES}.items():
        d = node.describe_parameter(name)
        assert desc in d.description
        rng = d.floating_point_range or d.integer_range
        assert len(rng) == 1 and (rng[0].from_value, rng[0].to_value) == (lo, hi), name
        assert d.read_only, name
    for name in ("q_diag", "r_diag"):
        assert not node.describe_parameter(name).read_only
    assert node.describe_parameter("formulation").read_only


def test_integer_override_for_a_double_is_accepted(make_node):
    node = make_node("mass:=1500", "q_diag:=[1, 2, 3, 4, 5, 6]")
    values = RP.declare(node, RP.vehicle_specs() + [s for s in RP.controller_specs() if s.name == "q_diag"])
    assert values["mass"] == 1500.0 and isinstance(values["mass"], float)
    assert values["q_diag"] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


@pytest.mark.parametrize("override, reason", [
    ("ts:=2.0", "parameter ts"),
    ("horizon:=0", "parameter horizon"),
    ("formulation:=mpc", "not one of"),
    ("mass:=abc", "parameter mass"),
])
def test_bad_override_is_a_config_error(make_node, override, reason):
    node = make_node(override)
    with pytest.raises(RP.ConfigError, match=reason):
        RP.declare(node, RP.controller_specs())


def test_node_main_freezes_start_up_objects_before_spinning():
    """A node's start-up objects are out of the cyclic collector's sight before the first spin
    (a full collection over rclpy + numpy + numba took about 30 ms)."""
    import gc
    seen = {}

    def factory(context, stop):
        node = rclpy.create_node("freeze_probe", context=context)
        garbage = [[] for _ in range(1000)]  # allocated at start-up, like the node's own state
        node.keep = garbage

        def tick():
            seen["frozen"] = gc.get_freeze_count()
            node.exit_code = 0
        node.create_timer(0.01, tick)
        return node

    import signal
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}  # node_main installs its own
    gc.unfreeze()
    try:
        assert RP.node_main("freeze_probe", "probe", [], factory, ["probe"]) == 0
        assert seen["frozen"] > 1000  # at least the factory's own start-up objects
    finally:
        gc.unfreeze()
        for sig, h in handlers.items():
            signal.signal(sig, h)


# ------------------------------------------------------------------ h1a: shared node machinery
def test_exit_codes():
    assert (RP.EXIT_OK, RP.EXIT_RUNTIME, RP.EXIT_CONFIG, RP.EXIT_RUN_FAILED) == (0, 1, 2, 3)


def test_coerced_override_keeps_descriptor_range_and_read_only(make_node):
    """int -> double through public rclpy API only (no node._parameter_overrides): the declared
    parameter is a double with its range and read-only flag; out of range and wrong types are
    ConfigErrors. Fails when rclpy's declare/undeclare/ignore_override behaviour changes."""
    from rclpy.parameter import Parameter
    node = make_node("mass:=1500", "lf:=1")
    RP.declare(node, RP.vehicle_specs())
    p = node.get_parameter("mass")
    assert p.type_ == Parameter.Type.DOUBLE and p.value == 1500.0
    d = node.describe_parameter("mass")
    assert d.read_only and d.floating_point_range[0].from_value == P.VEHICLE_RANGES["mass"][0]
    assert not d.dynamic_typing
    node2 = make_node("mass:=-5")
    with pytest.raises(RP.ConfigError, match="parameter mass"):
        RP.declare(node2, RP.vehicle_specs())
    node3 = make_node("mass:=true")
    with pytest.raises(RP.ConfigError, match="parameter mass: wrong type"):
        RP.declare(node3, RP.vehicle_specs())
    node4 = make_node("mass:=[1, 2]")
    with pytest.raises(RP.ConfigError, match="parameter mass: wrong type"):
        RP.declare(node4, RP.vehicle_specs())


def test_no_private_rclpy_attribute_in_ros_params():
    import inspect
    src = inspect.getsource(RP)
    assert "_parameter_overrides" not in src


def test_rclpy_has_the_parameter_callbacks_the_nodes_use():
    import rclpy.node
    for name in ("add_on_set_parameters_callback", "add_post_set_parameters_callback",
                 "undeclare_parameter", "get_fully_qualified_name"):
        assert callable(getattr(rclpy.node.Node, name, None)), name


def test_weights_from_parameters_validates_without_applying():
    from rclpy.parameter import Parameter
    cur = P.ControllerConfig().weights
    assert RP.weights_from_parameters([Parameter("safe_decel", value=-1.0)], cur) is None
    w = RP.weights_from_parameters([Parameter("r_diag", value=[0.5, 1.0])], cur)
    assert w.r == (0.5, 1.0) and w.q == cur.q
    with pytest.raises(RP.ConfigError, match="q_diag needs 6 values"):
        RP.weights_from_parameters([Parameter("q_diag", value=[1.0])], cur)


def test_node_main_accepts_a_node_class():
    import signal
    import rclpy.node
    seen = {}

    class Tiny(rclpy.node.Node):
        def __init__(self, context=None, stop=None):
            super().__init__("tiny_class_probe", context=context)
            self.exit_code = None
            seen["stop"] = stop
            self.create_timer(0.01, self.done)

        def done(self):
            self.exit_code = RP.EXIT_RUN_FAILED

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        assert RP.node_main("tiny", "probe", [], Tiny, ["tiny"]) == RP.EXIT_RUN_FAILED
        assert seen["stop"] is not None
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)


def test_node_main_a_raising_callback_is_logged_and_exits_1():
    import signal
    import rclpy.node

    def factory(context, stop):
        node = rclpy.node.Node("raising_probe", context=context)

        def boom():
            raise RuntimeError("boom")
        node.create_timer(0.01, boom)
        return node

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        assert RP.node_main("raising", "probe", [], factory, ["raising"]) == RP.EXIT_RUNTIME
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)


def test_controller_node_class_is_module_level():
    from lpv_mpc_controller import node as N
    assert N.ControllerNode.__module__ == "lpv_mpc_controller.node"
    assert N.ControllerNode.__qualname__ == "ControllerNode"
    assert N.main.__code__.co_names.count("ControllerNode") == 1
    specs = {s.name: s for s in N.specs()}
    assert specs["mode"].default == "realtime" and specs["mode"].read_only
    for name in ("future_tolerance", "start_timeout", "path_frame", "state_frame", "diagnostic_period"):
        assert name in specs


def test_fault_injector():
    from lpv_mpc_controller.faults import FaultInjector, InjectedFault
    f = FaultInjector("step@2,path@*")
    f.maybe_raise("step")
    with pytest.raises(InjectedFault):
        f.maybe_raise("step")
    f.maybe_raise("step")
    for _ in range(3):
        with pytest.raises(InjectedFault):
            f.maybe_raise("path")
    assert not FaultInjector("")
    FaultInjector("").maybe_raise("step")


@pytest.mark.parametrize("frame", ["map", "", "odom_long_frame", "ünïcode"])
def test_path_frame_matches_rclpy(frame):
    from nav_msgs.msg import Path
    from rclpy.serialization import serialize_message
    raw = C.encode_path([1, 2], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0], frame)
    assert C.path_frame(raw) == frame
    m = Path()
    m.header.frame_id = frame
    assert C.path_frame(serialize_message(m)) == frame


def test_path_frame_takes_any_bytes():
    hypothesis = pytest.importorskip("hypothesis")
    from hypothesis import given, settings, strategies as st

    @settings(max_examples=300, deadline=None)
    @given(st.binary(max_size=64))
    def check(buf):
        try:
            C.path_frame(b"\x00\x01\x00\x00" + buf)
        except C.ConversionError:
            pass
    check()
    del hypothesis
