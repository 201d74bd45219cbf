"""In-process checks of the ROS glue: message conversions (exact numbers, the CDR path codec
against rclpy's own serialization) and parameter declaration (descriptors and ranges from the
params RANGES dicts, read-only flags, validation reasons)."""
import math
import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from lpv_mpc_av import params as P  # noqa: E402
from lpv_mpc_av import ros_conv as C  # noqa: E402
from lpv_mpc_av import ros_params as RP  # noqa: E402
from lpv_mpc_av.msg_math import measure_state, wire_yaw_array  # noqa: E402
from reference_publisher.references import make_reference  # noqa: E402
from reference_publisher.sampling import sample_waypoints  # noqa: E402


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
