"""The bag metadata as rosbag2 (Jazzy, Kilted/Rolling) decodes it with yaml-cpp.

rosbag2 is not installable here (no ROS distribution, only PyPI wheels), so a small C++ program
(test/compat/rosbag2_metadata_decode.cpp) reads the metadata with yaml-cpp exactly as
rosbag2_storage's decoder does (same keys, same yaml-cpp types). It is built when g++ and the
yaml-cpp headers are there (Debian: libyaml-cpp-dev), else these tests are skipped.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from lpv_mpc_av.bag.mcapscan import scan_mcap
from lpv_mpc_av.bag.qos import QosProfile
from lpv_mpc_av.bag.tools import update_custom_data
from lpv_mpc_av.bag.writer import BagWriter

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

SRC = Path(__file__).parent / "compat" / "rosbag2_metadata_decode.cpp"


@pytest.fixture(scope="module")
def decoder(tmp_path_factory):
    if shutil.which("g++") is None or not Path("/usr/include/yaml-cpp/yaml.h").is_file():
        pytest.skip("g++ or yaml-cpp headers (libyaml-cpp-dev) not installed")
    exe = tmp_path_factory.mktemp("compat") / "decode"
    p = subprocess.run(["g++", "-std=c++17", "-O1", "-o", str(exe), str(SRC), "-lyaml-cpp"],
                       capture_output=True, text=True, timeout=300)
    if p.returncode != 0:
        pytest.skip(f"cannot build the yaml-cpp decoder: {p.stderr[-500:]}")

    def decode(path, wrapped=False):
        r = subprocess.run([str(exe), str(path)] + (["--wrapped"] if wrapped else []),
                           capture_output=True, text=True, timeout=60)
        return r.returncode, r.stdout.strip()
    return decode


def _bag(d: Path, version: int):
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    with BagWriter(d, version=version) as w:
        w.add_topic("/car1/vehicle/state", "nav_msgs/msg/Odometry",
                    [QosProfile(), QosProfile(reliability="best_effort", depth=5)])
        w.add_topic("/car1/vehicle/start", "std_msgs/msg/Header",
                    [QosProfile(durability="transient_local", depth=1)])
        w.add_topic("/empty", "std_msgs/msg/Header", [])
        for k in range(10):
            w.write("/car1/vehicle/state", 1_797_000_000 * 10**9 + k, serialize_message(Odometry()))
    update_custom_data(d, {"lpv_mpc_av.scenario": "u_shape",
                           "lpv_mpc_av.controller_params": "ts: 0.05\nq_diag: [1.0, 2.0]\n",
                           "quote": "a: 'b' # not a comment"})


@pytest.mark.parametrize("version", [9, 8])
def test_rosbag2_decodes_both_metadata_records_and_metadata_yaml(tmp_path, decoder, version):
    d = tmp_path / f"v{version}"
    _bag(d, version)
    scan = scan_mcap(next(d.glob("*.mcap")), strict=True)
    records = scan.rosbag2_records()
    assert len(records) == 2
    for i, rec in enumerate(records):
        f = tmp_path / f"record{i}.yaml"
        f.write_text(rec["serialized_metadata"])
        rc, out = decoder(f)
        assert rc == 0, out
        assert out.startswith(f"OK version={version} ")
    assert "topics=3 custom_data=3 ros_distro=kilted" in out  # the closing record
    rc, out = decoder(d / "metadata.yaml", wrapped=True)
    assert rc == 0 and "topics=3 custom_data=3" in out, out


def test_the_wrapped_record_is_what_rosbag2_rejects(tmp_path, decoder):
    """The check discriminates: the record as this package wrote it before (the mapping under
    rosbag2_bagfile_information) fails as it did in `ros2 bag play`."""
    d = tmp_path / "w"
    _bag(d, 9)
    rc, out = decoder(d / "metadata.yaml")  # a wrapped document read as a bare record
    assert rc == 1 and "invalid node" in out, out  # yaml-cpp 0.8 adds: first invalid key "version"
