"""Bag writer/reader/tools without ROS processes: format, readers, repair, clear errors."""
from __future__ import annotations

import math
import shutil
import subprocess
import sys

import pytest
import yaml

from lpv_mpc_av.bag import (BagCorruptError, BagTruncatedError, MetadataError,
                            MissingTopicsError, UnknownMessageTypeError)
from lpv_mpc_av.bag import metadata as md_mod
from lpv_mpc_av.bag.qos import QosProfile, dump_profiles, parse_profiles
from lpv_mpc_av.bag.reader import load_run, read_bag
from lpv_mpc_av.bag.tools import bag_info, repair_bag, validate_bag
from lpv_mpc_av.bag.writer import BagWriter
from av_foundation.msg_math import wire_yaw, yaw_to_quat

from test_bag_support import ROOT, make_source_bag

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

N = 600


def rosbag2_decode(text: str) -> dict:
    """What rosbag2's MCAP plugin (Jazzy, Kilted/Rolling) does with serialized_metadata:
    YAML::convert<BagMetadata>::decode on the loaded node (rosbag2_storage/yaml.hpp), i.e. the
    bare mapping with these keys and types; a missing key is yaml-cpp's `invalid node`."""
    node = yaml.safe_load(text)
    assert isinstance(node, dict), "not a mapping"
    for key in ("version", "storage_identifier", "duration", "starting_time", "message_count",
                "topics_with_message_count", "relative_file_paths", "compression_format",
                "compression_mode", "files", "custom_data", "ros_distro"):
        assert key in node, f'invalid node; first invalid key: "{key}"'
    assert isinstance(node["version"], int) and node["version"] >= 8
    assert isinstance(node["duration"]["nanoseconds"], int)
    assert 0 <= node["starting_time"]["nanoseconds_since_epoch"] < 2**64
    for t in node["topics_with_message_count"]:
        tm = t["topic_metadata"]
        assert {"name", "type", "serialization_format", "offered_qos_profiles",
                "type_description_hash"} <= set(tm) and isinstance(t["message_count"], int)
        assert isinstance(tm["offered_qos_profiles"], list if node["version"] >= 9 else str)
    for f in node["files"]:
        assert {"path", "starting_time", "duration", "message_count"} <= set(f)
    cd = node["custom_data"]  # rosbag2's own convert: null or a map of string -> string
    assert cd is None or (isinstance(cd, dict) and all(isinstance(v, str) for v in cd.values()))
    assert isinstance(node["ros_distro"], str)
    return node


def _joint_state_cdr(names, positions):
    """JointState CDR from rosbags: rclpy's serialize_message (Kilted wheels) appends 8 stray
    bytes to JointState, which strict CDR readers reject; DDS payloads do not have them."""
    import numpy as np

    from lpv_mpc_av.bag.msgdefs import _store
    ts = _store()
    t = ts.types
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                        frame_id=""),
        name=list(names), position=np.array(positions, dtype=float),
        velocity=np.array([], dtype=float), effort=np.array([], dtype=float))
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def _run_bag(path, version=9, n=N):
    """A small run-contract bag with known values; returns the expected values."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from rclpy.serialization import serialize_message

    with BagWriter(path, version=version, chunk_size=8192) as w:
        w.add_topic("/vehicle/state", "nav_msgs/msg/Odometry", [QosProfile(history="unknown", depth=0)])
        w.add_topic("/control/command", "sensor_msgs/msg/JointState", [QosProfile()])
        w.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", [QosProfile()])
        w.add_topic("/reference/full_path", "nav_msgs/msg/Path",
                    [QosProfile(durability="transient_local", depth=1)])
        path_msg = Path()
        for i in range(20):
            ps = PoseStamped()
            ps.pose.position.x, ps.pose.position.y = float(i), 2.0 * i
            ps.pose.orientation.z, ps.pose.orientation.w = yaw_to_quat(0.1 * i)
            path_msg.poses.append(ps)
        w.write("/reference/full_path", 0, serialize_message(path_msg))
        for k in range(n):
            ns = 5_000_000 * k + 1
            o = Odometry()
            o.header.stamp.sec, o.header.stamp.nanosec = divmod(ns, 10**9)
            o.pose.pose.position.x, o.pose.pose.position.y = 0.5 * k, -0.25 * k
            o.pose.pose.orientation.z, o.pose.pose.orientation.w = yaw_to_quat(0.01 * k - 3.0)
            o.twist.twist.linear.x, o.twist.twist.linear.y = 4.0 + 0.001 * k, 0.2
            o.twist.twist.angular.z = -0.1
            w.write("/vehicle/state", ns, serialize_message(o))
            if k % 4 == 0:
                w.write("/control/command", ns, _joint_state_cdr(["acceleration", "steering_angle"],
                                                                 [0.3, -0.02 * k]))
                da = DiagnosticArray(status=[DiagnosticStatus(
                    name="mpc", message="ok", values=[KeyValue(key="solve_ms", value=str(k))])])
                w.write("/diagnostics", ns, serialize_message(da))
    return {"n": n, "ncmd": len(range(0, n, 4))}


@pytest.fixture()
def bag(tmp_path):
    d = tmp_path / "run1"
    _run_bag(d)
    return d


def test_metadata_yaml_is_rosbag2_v9(bag):
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())
    info = doc["rosbag2_bagfile_information"]
    assert list(info) == ["version", "storage_identifier", "duration", "starting_time",
                          "message_count", "topics_with_message_count", "compression_format",
                          "compression_mode", "relative_file_paths", "files", "custom_data",
                          "ros_distro"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["relative_file_paths"] == ["run1_0.mcap"]
    assert info["message_count"] == N + 2 * 150 + 1
    assert info["starting_time"]["nanoseconds_since_epoch"] == 0
    assert info["duration"]["nanoseconds"] == 5_000_000 * (N - 1) + 1
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    st = topics["/vehicle/state"]
    assert st["message_count"] == N
    assert st["topic_metadata"]["type"] == "nav_msgs/msg/Odometry"
    assert st["topic_metadata"]["serialization_format"] == "cdr"
    assert st["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    qos = topics["/reference/full_path"]["topic_metadata"]["offered_qos_profiles"]
    assert isinstance(qos, list) and qos[0]["durability"] == "transient_local"
    assert qos[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert info["files"][0]["path"] == "run1_0.mcap" and info["files"][0]["message_count"] == info["message_count"]


def test_mcap_layout_profile_schemas_channels(bag):
    from mcap.reader import make_reader
    with open(bag / "run1_0.mcap", "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        summary = r.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        odom = schemas["nav_msgs/msg/Odometry"]
        assert odom.encoding == "ros2msg"
        text = odom.data.decode()
        # full definition with every dependency, rosbag2's separator format
        for dep in ("std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/PoseWithCovariance",
                    "geometry_msgs/Quaternion", "geometry_msgs/Vector3"):
            assert ("=" * 80 + "\nMSG: " + dep + "\n") in text
        chans = {c.topic: c for c in summary.channels.values()}
        assert all(c.message_encoding == "cdr" for c in chans.values())
        q = parse_profiles(chans["/reference/full_path"].metadata["offered_qos_profiles"])
        assert q[0].latched
        assert chans["/vehicle/state"].metadata["topic_type_hash"].startswith("RIHS01_")
        idx = list(summary.chunk_indexes)
        assert idx and all(c.compression == "zstd" for c in idx)
        assert summary.statistics.message_count == N + 301
        records = [m for m in r.iter_metadata()]
    # exactly what rosbag2's writer writes: a `rosbag2` record at open and one at close, each
    # with the one key serialized_metadata = the bare BagMetadata mapping
    assert [m.name for m in records] == ["rosbag2", "rosbag2"]
    assert all(list(m.metadata) == ["serialized_metadata"] for m in records)
    first, last = (rosbag2_decode(m.metadata["serialized_metadata"]) for m in records)
    assert first["message_count"] == 0 and first["topics_with_message_count"] == []
    assert first["starting_time"]["nanoseconds_since_epoch"] == 2**63 - 1
    assert last["message_count"] == N + 301 and last["ros_distro"] == "kilted"
    assert last == yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_three_readers_agree(bag):
    # 1. rosbags AnyReader (through read_bag)
    msgs = read_bag(bag)
    assert {k: len(v) for k, v in msgs.items()} == {
        "/vehicle/state": N, "/control/command": 150, "/diagnostics": 150, "/reference/full_path": 1}
    xs1 = [m.pose.pose.position.x for _, m in msgs["/vehicle/state"]]
    assert xs1 == [0.5 * k for k in range(N)]
    # 2. mcap reader + mcap-ros2-support decoder, with CRC validation
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    xs2, times2 = [], []
    with open(bag / "run1_0.mcap", "rb") as f:
        for _s, ch, m, dec in make_reader(f, decoder_factories=[DecoderFactory()],
                                          validate_crcs=True).iter_decoded_messages():
            if ch.topic == "/vehicle/state":
                xs2.append(dec.pose.pose.position.x)
                times2.append(m.log_time)
                assert m.publish_time == m.log_time
    assert xs2 == xs1
    assert times2 == [t for t, _ in msgs["/vehicle/state"]]
    # 3. CRC-validating pass over every record (both ours and the mcap stream reader's)
    report = validate_bag(bag, expect_topics=["/vehicle/state"])
    assert report.messages == N + 301 and report.decoded == N + 301 and report.chunks >= 2


def test_load_run_arrays(bag):
    run = load_run(bag)
    assert len(run.state) == N and len(run.command) == 150
    k = 7
    assert run.state.x[k] == 0.5 * k and run.state.y[k] == -0.25 * k
    assert run.state.yaw[k] == wire_yaw(0.01 * k - 3.0)
    assert run.state.vx[k] == 4.0 + 0.001 * k and run.state.yaw_rate[k] == -0.1
    # times relative to the run's origin: no vehicle/start here, so the first state stamp (1 ns)
    assert run.t0_ns == 1 and run.state.t[0] == 0.0 and run.state.stamp[0] == 0.0
    assert run.state.stamp_ns[3] == 15_000_001 and run.state.stamp[3] == pytest.approx(0.015)
    assert run.command.delta[1] == -0.02 * 4 and run.command.a[1] == 0.3  # by JointState name
    t, v = run.diagnostic("solve_ms", name="mpc")
    assert list(v[:3]) == [0.0, 4.0, 8.0] and len(t) == 150
    assert len(run.full_path) == 20 and run.full_path.y[3] == 6.0
    assert run.full_path.yaw[2] == pytest.approx(0.2)
    assert run.state.as_matrix().shape == (N, 6)


def test_origin_is_vehicle_start_and_namespaced_topics_are_found(tmp_path):
    """A 2026 lock-step bag under /car1: times relative to vehicle/start, exact in ns."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Header
    origin = 1_797_000_000 * 10**9
    d = tmp_path / "ns"
    with BagWriter(d) as w:
        w.add_topic("/car1/vehicle/start", "std_msgs/msg/Header", [QosProfile(durability="transient_local")])
        w.add_topic("/car1/vehicle/state", "nav_msgs/msg/Odometry", [QosProfile()])
        w.add_topic("/car1/control/command", "sensor_msgs/msg/JointState", [QosProfile()])
        h = Header()
        h.stamp.sec, h.stamp.nanosec = divmod(origin, 10**9)
        w.write("/car1/vehicle/start", origin, serialize_message(h))
        for k in range(5):
            o = Odometry()
            o.header.stamp.sec, o.header.stamp.nanosec = divmod(origin + 50_000_000 * k + 7, 10**9)
            w.write("/car1/vehicle/state", origin + 50_000_000 * k + 7, serialize_message(o))
            w.write("/car1/control/command", origin + 50_000_000 * k + 8,
                    _joint_state_cdr(["steering_angle", "acceleration"], [0.1, 0.2]))
    run = load_run(d)
    assert run.t0_ns == origin and len(run.state) == 5 and len(run.command) == 5
    assert run.state.stamp.tolist() == [(50_000_000 * k + 7) / 1e9 for k in range(5)]
    assert run.state.t[2] == 0.100000007 and run.command.delta[0] == 0.1
    assert set(read_bag(d, ["vehicle/state"], require=["/vehicle/state"])) == {"vehicle/state"}


def test_metadata_version_8_on_request(tmp_path):
    d = tmp_path / "v8"
    _run_bag(d, version=8, n=40)
    info = yaml.safe_load((d / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 8
    tm = info["topics_with_message_count"][0]["topic_metadata"]
    assert isinstance(tm["offered_qos_profiles"], str)  # v8: a YAML string, integer policies
    q = yaml.safe_load(tm["offered_qos_profiles"])
    assert q[0]["reliability"] == 1 and q[0]["durability"] == 2 and q[0]["history"] == 3
    from rosbags.highlevel import AnyReader
    with AnyReader([d]) as r:
        assert r.message_count == 40 + 2 * 10 + 1
        conn = next(c for c in r.connections if c.topic == "/reference/full_path")
        assert conn.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
    # repair keeps the version the bag was written with (from the QoS spelling)
    (d / "metadata.yaml").unlink()
    assert repair_bag(d).version == 8
    assert md_mod.read(d).version == 8


def test_qos_roundtrip_both_spellings():
    p = QosProfile(history="keep_last", depth=7, reliability="best_effort",
                   durability="transient_local", deadline_ns=1_500_000_000)
    for v in (8, 9):
        assert parse_profiles(dump_profiles([p], v)) == [p]


def test_truncated_bag_repair(tmp_path, bag):
    d = tmp_path / "cut"
    shutil.copytree(bag, d)
    (d / "metadata.yaml").unlink()
    f = d / "run1_0.mcap"
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(MetadataError, match="metadata.yaml is missing.*bag repair"):
        read_bag(d)
    info = bag_info(d)
    assert not info.from_metadata and 0 < info.message_count < N + 301
    assert "ends" in info.problem
    rep = repair_bag(d)
    assert rep.rewrote_mcap and rep.original.name == "run1_0.mcap.orig"
    msgs = read_bag(d)  # rosbags AnyReader opens the repaired bag
    xs = [m.pose.pose.position.x for _, m in msgs["/vehicle/state"]]
    assert 0 < len(xs) < N and xs == [0.5 * k for k in range(len(xs))]  # a clean prefix
    assert validate_bag(d).messages == rep.messages


def test_repair_broken_metadata_without_rewrite(tmp_path, bag):
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [this is: not, metadata\n")
    with pytest.raises(MetadataError, match="not valid YAML"):
        read_bag(bag)
    rep = repair_bag(bag, rewrite="auto")
    assert not rep.rewrote_mcap  # the MCAP was fine: only metadata.yaml is rebuilt
    assert validate_bag(bag).messages == N + 301


def _cli(*args):
    p = subprocess.run([sys.executable, "-m", "lpv_mpc_av.cli", "bag", *map(str, args)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    return p.returncode, p.stdout, p.stderr


def test_cli_errors_are_one_line(tmp_path, bag):
    # truncated MCAP, metadata.yaml still claiming the full count
    d = tmp_path / "trunc"
    shutil.copytree(bag, d)
    f = d / "run1_0.mcap"
    f.write_bytes(f.read_bytes()[:-300])
    rc, out, err = _cli("validate", d)
    assert rc != 0 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "run1_0.mcap" in err and ("ends" in err or "footer" in err)
    with pytest.raises(BagTruncatedError):
        read_bag(d)
    # damaged chunk: flip bytes inside the first chunk's compressed data
    d2 = tmp_path / "crc"
    shutil.copytree(bag, d2)
    f = d2 / "run1_0.mcap"
    data = bytearray(f.read_bytes())
    i = data.index(b"zstd") + 40
    data[i:i + 8] = bytes(b ^ 0xFF for b in data[i:i + 8])
    f.write_bytes(bytes(data))
    rc, out, err = _cli("validate", d2)
    assert rc != 0 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "damaged chunk" in err and ("CRC" in err or "decompression" in err)
    with pytest.raises(BagCorruptError, match="damaged chunk"):
        read_bag(d2)
    # not an MCAP at all
    d3 = tmp_path / "garbage"
    shutil.copytree(bag, d3)
    (d3 / "run1_0.mcap").write_bytes(b"this is not a bag" * 10)
    rc, out, err = _cli("info", d3)
    assert rc != 0 and "not an MCAP file (bad magic)" in err and "Traceback" not in err
    # missing topics
    rc, out, err = _cli("validate", bag, "--contract", "lockstep")
    assert rc != 0 and "lacks expected topics: /reference/path" in err and "/clock" in err
    rc, out, err = _cli("validate", bag, "--contract")  # auto: no /clock, so real time
    assert rc != 0 and "/reference/path" in err and "/vehicle/start" in err and "/clock" not in err
    with pytest.raises(MissingTopicsError, match="lacks expected topics: /clock"):
        read_bag(bag, require=["/vehicle/state", "/clock"])
    # no bag
    rc, out, err = _cli("info", tmp_path / "nope")
    assert rc != 0 and err.strip() == f"lpv-mpc bag info: error: no bag at {tmp_path / 'nope'}"
    # and the good one
    rc, out, err = _cli("info", bag)
    assert rc == 0 and "/vehicle/state" in out and "nav_msgs/msg/Odometry" in out and str(N) in out
    assert "Duration:       2.995 s" in out


def test_contract_per_mode_and_namespace():
    from lpv_mpc_av.bag import contract as C
    lock = C.contract_topics("lockstep")
    real = C.contract_topics("realtime", "/car1")
    assert "/clock" in lock and "/vehicle/start" in lock and "/vehicle/state" in lock
    assert "/clock" not in real and "/car1/vehicle/start" in real and "/diagnostics" in real
    assert "/car1/control/command" in real
    topics = ["/car1/vehicle/state", "/diagnostics"]
    assert C.find_namespace(topics) == "/car1" and C.find_namespace(["/vehicle/state"]) == "/"
    assert C.bag_topic(topics, "vehicle/state") == "/car1/vehicle/state"
    assert C.detect_mode(topics) == "realtime" and C.detect_mode(topics + ["/clock"]) == "lockstep"
    assert C.detect_mode(topics + ["/clock"], {C.MODE_KEY: "realtime"}) == "realtime"


def test_unknown_message_type(tmp_path):
    with pytest.raises(UnknownMessageTypeError, match="unknown message type foo_msgs/msg/Bar"):
        BagWriter(tmp_path / "u1").add_topic("/x", "foo_msgs/msg/Bar")
    # a bag whose channel has no schema for a type nobody knows
    from mcap.writer import Writer
    d = tmp_path / "u2"
    d.mkdir()
    with open(d / "u2_0.mcap", "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("foo_msgs/msg/Bar", "ros2msg", b"")
        cid = w.register_channel("/x", "cdr", sid, {"offered_qos_profiles": ""})
        w.add_message(cid, 1, b"\x00\x01\x00\x00", 1)
        w.finish()
    repair_bag(d)
    with pytest.raises(UnknownMessageTypeError, match="topic /x has unknown message type foo_msgs/msg/Bar"):
        read_bag(d)
    rc, out, err = _cli("validate", d)
    assert rc != 0 and "foo_msgs/msg/Bar" in err and "Traceback" not in err


def test_bag_exists_and_empty_bag(tmp_path):
    from lpv_mpc_av.bag import BagExistsError
    d = tmp_path / "src"
    make_source_bag(d, seconds=0.1)
    with pytest.raises(BagExistsError, match="already exists"):
        BagWriter(d)
    e = tmp_path / "empty"
    BagWriter(e).close()
    md = md_mod.read(e)
    assert md.message_count == 0 and md.starting_time_ns == 2**63 - 1 and md.duration_ns == 0
    assert read_bag(e) == {}
    assert math.isclose(bag_info(d).duration_s, 0.09)
