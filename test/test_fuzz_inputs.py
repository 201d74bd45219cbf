"""Property-based tests (hypothesis) of every decoder and loader that takes outside data:
raw nav_msgs/Path and nav_msgs/Odometry CDR bytes (random and mutated valid messages; valid
ones compared with rclpy's own serialization, and with a big-endian serialization by rosbags),
CSV paths (av_foundation.references) and parameter / weights YAML (av_foundation.params).

The property everywhere: a clear error of the module's own type (ConversionError,
WaypointError, ReferenceError, ParameterError) or a valid result; never another exception and
never a NaN out (what a decoder lets through, the controller core refuses with a finite
safe command).
"""
import math
import string

import numpy as np
import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from av_foundation import params as P  # noqa: E402
from av_foundation.params import ParameterError, thesis_preset  # noqa: E402
from lpv_mpc_controller.core import ControllerCore  # noqa: E402
from av_foundation.references import ReferenceError, load_csv_path  # noqa: E402
from av_foundation.waypoints import WaypointError  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large])

floats_any = st.floats(allow_nan=True, allow_infinity=True, width=64)
floats_sane = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


class CoreProbe:
    """One controller core, fed with increasing stamps: every command must be finite."""

    def __init__(self):
        self.core = ControllerCore(thesis_preset("ramp", "lpv"))
        self.t = 0
        self.x = np.array([10.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    def command(self, t_ns=None, x=None, wp=None):
        self.t += 50_000_000
        cmd = self.core.compute(self.t if t_ns is None else t_ns, self.x if x is None else x, wp)
        assert cmd.u.shape == (2,) and np.all(np.isfinite(cmd.u)), cmd
        assert abs(cmd.u[0]) <= self.core.cfg.constraints.delta_max + 1e-12
        return cmd


@pytest.fixture(scope="module")
def probe():
    return CoreProbe()


# ------------------------------------------------------------------ nav_msgs/Path CDR
rclpy = pytest.importorskip("rclpy")
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from av_foundation.ros import conv as C  # noqa: E402

frame_ids = st.text(alphabet=string.ascii_letters + string.digits + "_/", max_size=12)
quats = st.one_of(
    st.floats(-4, 4).map(lambda yaw: (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))),  # unit, planar
    st.tuples(floats_any, floats_any, floats_any, floats_any),                          # anything
    st.tuples(st.floats(0.0, 3.0), st.floats(-4, 4)).map(                                # scaled
        lambda s: (0.0, 0.0, s[0] * math.sin(s[1] / 2), s[0] * math.cos(s[1] / 2))),
)
poses = st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1), frame_ids,
                  st.one_of(floats_sane, floats_any), st.one_of(floats_sane, floats_any), floats_any, quats)


def path_message(frame, header_stamp, items) -> Path:
    m = Path()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = header_stamp
    from geometry_msgs.msg import PoseStamped
    for sec, nsec, fid, x, y, z, (qx, qy, qz, qw) in items:
        ps = PoseStamped()
        ps.header.stamp.sec, ps.header.stamp.nanosec = sec, nsec
        ps.header.frame_id = fid
        p, q = ps.pose.position, ps.pose.orientation
        p.x, p.y, p.z = x, y, z
        q.x, q.y, q.z, q.w = qx, qy, qz, qw
        m.poses.append(ps)
    return m


def big_endian_path(frame, header_stamp, items) -> bytes:
    """The same Path serialized big-endian by an independent serializer (rosbags)."""
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    poses_ = [T["geometry_msgs/msg/PoseStamped"](
        header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=fid),
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))
        for sec, nsec, fid, x, y, z, (qx, qy, qz, qw) in items]
    msg = T["nav_msgs/msg/Path"](header=Header(stamp=Time(sec=header_stamp[0], nanosec=header_stamp[1]),
                                               frame_id=frame), poses=poses_)
    return bytes(ts.serialize_cdr(msg, "nav_msgs/msg/Path", little_endian=False))


def same_waypoints(a, b):
    assert np.array_equal(a.t_ns, b.t_ns)
    for k in ("x", "y", "yaw"):
        assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    assert a.problem == b.problem


def check_path_result(buf, probe):
    """decode_path: ConversionError or Waypoints; what validates is finite; the core answers finitely."""
    try:
        wp = C.decode_path(buf)
    except C.ConversionError:
        return None
    assert wp.t_ns.dtype == np.int64 and wp.x.shape == wp.y.shape == wp.yaw.shape == wp.t_ns.shape
    try:
        wp.validate(probe.core.cfg.constraints.domain_position_max)
    except WaypointError:
        pass
    else:
        assert np.all(np.isfinite(wp.x)) and np.all(np.isfinite(wp.y)) and np.all(np.isfinite(wp.yaw))
    t0 = int(wp.t_ns[0]) if len(wp) else None
    probe.command(wp=wp)
    if t0 is not None and t0 > probe.t:
        probe.command(t_ns=t0, wp=wp)
        probe.t = max(probe.t, t0)
    return wp


@FUZZ
@given(frame=frame_ids, header=st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1)),
       items=st.lists(poses, max_size=12))
def test_valid_paths_decode_as_rclpy_and_big_endian_alike(frame, header, items, probe):
    m = path_message(frame, header, items)
    ours = C.decode_path(serialize_message(m))
    same_waypoints(ours, C.waypoints_from_path(m))
    same_waypoints(C.decode_path(big_endian_path(frame, header, items)), ours)
    check_path_result(serialize_message(m), probe)


def _good_path_bytes():
    t = 1_000_000_000 + np.arange(12, dtype=np.int64) * 50_000_000
    return C.encode_path(t, 10.0 * np.arange(12) * 0.05, np.zeros(12), np.zeros(12), "map")


@FUZZ
@given(data=st.data())
def test_mutated_path_bytes_give_a_clear_error_or_a_usable_path(data, probe):
    buf = bytearray(_good_path_bytes())
    for _ in range(data.draw(st.integers(1, 6))):
        kind = data.draw(st.sampled_from(["byte", "u32", "truncate", "extend", "insert"]))
        if kind == "byte" and buf:
            buf[data.draw(st.integers(0, len(buf) - 1))] = data.draw(st.integers(0, 255))
        elif kind == "u32" and len(buf) >= 4:  # a length or count field claiming anything
            i = data.draw(st.integers(0, len(buf) - 4))
            buf[i:i + 4] = data.draw(st.sampled_from([0xFFFFFFFF, 0x7FFFFFFF, 0, 1, 81, 10**6])).to_bytes(4, "little")
        elif kind == "truncate":
            buf = buf[:data.draw(st.integers(0, len(buf)))]
        elif kind == "extend":
            buf += data.draw(st.binary(max_size=64))
        elif kind == "insert" and buf:
            i = data.draw(st.integers(0, len(buf)))
            buf[i:i] = data.draw(st.binary(min_size=1, max_size=16))
    check_path_result(bytes(buf), probe)


@FUZZ
@given(buf=st.binary(max_size=300))
def test_random_bytes_as_a_path(buf, probe):
    check_path_result(buf, probe)


def test_huge_pose_count_is_refused_before_allocating():
    """The issue's 24-byte message: header, empty frame id, pose count 0xFFFFFFFF."""
    # encapsulation (4), stamp (8), frame_id length 1 (4) and its NUL (1), padding (3), pose count (4)
    buf = b"\x00\x01\x00\x00" + (0).to_bytes(8, "little") + (1).to_bytes(4, "little") + b"\x00" + b"\x00" * 3 \
        + (0xFFFFFFFF).to_bytes(4, "little")
    with pytest.raises(C.ConversionError, match="claims 4294967295 poses"):
        C.decode_path(buf)
    big = b"\x00\x00\x00\x00" + buf[4:12] + (0xFFFFFFF0).to_bytes(4, "big") + buf[16:]
    with pytest.raises(C.ConversionError, match="frame_id claims"):
        C.decode_path(big)
    with pytest.raises(C.ConversionError, match="encapsulation"):
        C.decode_path(b"\x00\x07\x00\x00" + buf[4:])


# ------------------------------------------------------------------ nav_msgs/Odometry CDR
def _good_state_bytes():
    return serialize_message(C.state_msg(5_000_000_000, [10.0, 0.1, 0.3, 0.01, 5.0, 6.0]))


def check_state_result(buf, probe, wp):
    try:
        t_ns, x = C.decode_state(buf)
    except C.ConversionError:
        return
    assert x.shape == (6,)
    cmd = probe.command(t_ns=max(probe.t, t_ns) + 1, x=x, wp=wp)
    probe.t = max(probe.t, t_ns) + 1
    if not np.all(np.isfinite(x)):
        assert cmd.level == 2 and cmd.safe


@pytest.fixture(scope="module")
def long_path():
    from av_foundation.waypoints import Waypoints
    t = np.arange(0, 10**12, 50_000_000 * 1000, dtype=np.int64)
    return Waypoints(t_ns=t, x=10.0 * t / 1e9, y=np.zeros(t.shape), yaw=np.zeros(t.shape))


@FUZZ
@given(data=st.data())
def test_mutated_odometry_bytes_give_a_clear_error_or_a_refused_or_valid_state(data, probe, long_path):
    buf = bytearray(_good_state_bytes())
    for _ in range(data.draw(st.integers(1, 6))):
        kind = data.draw(st.sampled_from(["byte", "double", "u32", "truncate"]))
        if len(buf) < 8:
            break
        if kind == "byte":
            buf[data.draw(st.integers(0, len(buf) - 1))] = data.draw(st.integers(0, 255))
        elif kind == "double":  # any field value, NaN, Inf and 1e300 included
            i = data.draw(st.integers(0, len(buf) - 8))
            buf[i:i + 8] = np.float64(data.draw(st.one_of(floats_any, st.just(1e300)))).tobytes()
        elif kind == "u32":
            i = data.draw(st.integers(0, len(buf) - 4))
            buf[i:i + 4] = data.draw(st.sampled_from([0xFFFFFFFF, 0x7FFFFFFF, 0, 10**6])).to_bytes(4, "little")
        else:
            buf = buf[:data.draw(st.integers(0, len(buf)))]
    check_state_result(bytes(buf), probe, long_path)


@FUZZ
@given(buf=st.binary(max_size=800))
def test_random_bytes_as_odometry(buf, probe, long_path):
    check_state_result(buf, probe, long_path)


@FUZZ
@given(fields=st.tuples(floats_any, floats_any, floats_any, floats_any, floats_any, floats_any), q=quats)
def test_any_odometry_values_give_a_finite_command(fields, q, probe, long_path):
    m = Odometry()
    m.header.stamp.sec = 100
    tw, p, o = m.twist.twist, m.pose.pose.position, m.pose.pose.orientation
    tw.linear.x, tw.linear.y, tw.angular.z, p.x, p.y, _ = fields
    o.x, o.y, o.z, o.w = q
    check_state_result(serialize_message(m), probe, long_path)


# ------------------------------------------------------------------ CSV paths
csv_cells = st.one_of(floats_any.map(repr), st.floats(-1e12, 1e12).map(str), st.integers(-10**6, 10**6).map(str),
                      st.sampled_from(["t", "X", "Y", "time", "", "nan", "1e300", "-1e309", "abc", " 3 "]),
                      st.text(max_size=6))
csv_rows = st.lists(st.lists(csv_cells, min_size=1, max_size=4), max_size=12)


def check_csv(path, speed):
    try:
        ref = load_csv_path(path, speed=speed)
    except ReferenceError:
        return
    s = ref.sample(np.linspace(-1.0, ref.t_end + 5.0, 64))
    for k in ("x", "y", "psi", "v", "psidot"):
        assert np.all(np.isfinite(getattr(s, k))), k
    assert np.all(np.isfinite(ref.initial_state()))


@FUZZ
@given(rows=csv_rows, speed=st.one_of(st.none(), floats_any, st.floats(0.1, 40)))
def test_csv_paths_load_or_give_a_reference_error(rows, speed, tmp_path_factory):
    path = tmp_path_factory.mktemp("csv") / "p.csv"
    path.write_text("\n".join(",".join(r) for r in rows))
    check_csv(path, speed)


@FUZZ
@given(raw=st.binary(max_size=400))
def test_binary_csv_gives_a_reference_error(raw, tmp_path_factory):
    path = tmp_path_factory.mktemp("csvb") / "p.csv"
    path.write_bytes(raw)
    check_csv(path, 10.0)


@FUZZ
@given(pts=st.lists(st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)), min_size=2, max_size=10),
       dt=st.lists(st.floats(1e-9, 1e3), min_size=9, max_size=9), timed=st.booleans())
def test_numeric_csv_paths_sample_finite(pts, dt, timed, tmp_path_factory):
    path = tmp_path_factory.mktemp("csvn") / "p.csv"
    t = np.concatenate([[0.0], np.cumsum(dt)])[:len(pts)]
    lines = [(f"{t[i]!r},{x!r},{y!r}" if timed else f"{x!r},{y!r}") for i, (x, y) in enumerate(pts)]
    path.write_text("\n".join(lines))
    check_csv(path, 15.0)


# ------------------------------------------------------------------ parameter / weights YAML
yaml_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30), floats_any, st.text(max_size=8),
                         st.binary(max_size=8))
yaml_values = st.recursive(yaml_scalars, lambda ch: st.one_of(st.lists(ch, max_size=8),
                                                               st.dictionaries(st.text(max_size=5), ch, max_size=4)),
                           max_leaves=12)
KEYS = sorted(P.MPC_KEYS | P.CONSTRAINT_KEYS | P.VEHICLE_KEYS | {"formulation", "q_diag", "r_diag"})
numbers = st.one_of(st.lists(st.floats(0, 100), min_size=2, max_size=6), yaml_values)


def check_yaml_file(path):
    """Every loader: ParameterError or a valid, finite result."""
    for load in (lambda: P.load_ros_params(path), lambda: P.load_ros_params(path, "controller"),
                 lambda: P.load_weights(str(path)), lambda: P.vehicle_from_file(path),
                 lambda: P.controller_config_from_params(P.load_ros_params(path, "controller"))):
        try:
            out = load()
        except ParameterError:
            continue
        if isinstance(out, P.Weights):
            assert all(math.isfinite(v) for v in out.q + out.r)
        elif isinstance(out, P.ControllerConfig):
            import dataclasses
            for part in (out.mpc, out.constraints, out.vehicle):
                assert all(math.isfinite(v) for v in dataclasses.asdict(part).values() if not isinstance(v, str))


@FUZZ
@given(params=st.dictionaries(st.sampled_from(KEYS), numbers, max_size=8))
def test_structured_parameter_files_load_or_give_a_parameter_error(params, tmp_path_factory):
    path = tmp_path_factory.mktemp("yaml") / "controller.yaml"
    path.write_text(yaml.safe_dump({"controller": {"ros__parameters": params}}))
    check_yaml_file(path)


@FUZZ
@given(doc=yaml_values)
def test_any_yaml_document_loads_or_gives_a_parameter_error(doc, tmp_path_factory):
    path = tmp_path_factory.mktemp("yamld") / "w.yaml"
    path.write_text(yaml.safe_dump(doc))
    check_yaml_file(path)


@FUZZ
@given(text=st.one_of(st.text(max_size=200), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))),
       raw=st.booleans())
def test_arbitrary_text_or_bytes_as_parameter_files(text, raw, tmp_path_factory):
    path = tmp_path_factory.mktemp("yamlt") / "w.yaml"
    if raw:
        path.write_bytes(text.encode("latin-1", "replace"))
    else:
        path.write_text(text, encoding="utf-8", errors="replace")
    check_yaml_file(path)


@pytest.mark.parametrize("text", ["controller:\n  ros__parameters:\n    horizon: 2001-02-30\n",   # impossible date
                                  "controller:\n  ros__parameters:\n    horizon: " + "9" * 400 + "\n",
                                  "controller:\n  ros__parameters:\n    q_diag: " + "[" * 3000 + "\n",
                                  "controller:\n  ros__parameters:\n    q_diag: !!binary aGVsbG8=\n    r_diag: [1, 1]\n",
                                  "controller: {ros__parameters: {1: 2}}\n"])
def test_known_yaml_traps(text, tmp_path):
    path = tmp_path / "w.yaml"
    path.write_text(text)
    check_yaml_file(path)
    with pytest.raises(ParameterError):
        P.controller_config_from_params(P.load_ros_params(path, "controller"))
    assume(True)
