"""The Fast DDS profile variable of each distribution (lpv_mpc_av.procs.dds_profile_env) and the
distribution the package reports (procs.ros_distro, written into bags).

Fast DDS 2 (Jazzy) reads only FASTRTPS_DEFAULT_PROFILES_FILE, Fast DDS 3 (Kilted) reads
FASTDDS_DEFAULT_PROFILES_FILE and warns when the old name is set. The unit tests fake install
prefixes; the process tests (run on Kilted and, by `make test`, on Jazzy) check real sockets.
"""
import os
import pathlib
import subprocess
import sys
import time

import pytest
import yaml

from av_foundation import params
from lpv_mpc_av import procs

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

ROOT = pathlib.Path(__file__).resolve().parents[1]
LOOPBACK = str(ROOT / "config" / "fastdds_loopback.xml")
DDS, RTPS = procs.FASTDDS_VAR, procs.FASTRTPS_VAR


def fake_prefix(tmp_path, name, *, fastdds=None, rclpy_version=None) -> str:
    prefix = tmp_path / name
    share = prefix / "share"
    share.mkdir(parents=True)
    if fastdds:
        (share / fastdds / "cmake").mkdir(parents=True)
    if rclpy_version:
        (share / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
        (share / "ament_index" / "resource_index" / "packages" / "rclpy").write_text("")
        (share / "rclpy").mkdir()
        (share / "rclpy" / "package.xml").write_text(f"<package><name>rclpy</name><version>{rclpy_version}"
                                                     f"</version></package>")
    return str(prefix)


@pytest.fixture
def no_venv_prefix(tmp_path, monkeypatch):
    """This interpreter's prefix (a venv with ROS wheels) out of the way."""
    monkeypatch.setattr(sys, "prefix", fake_prefix(tmp_path, "python"))


@pytest.mark.parametrize("fastdds, distro, expected", [
    ("fastrtps", None, {2}), ("fastdds", None, {3}), (None, "jazzy", {2}), (None, "humble", {2}),
    (None, "kilted", {3}), (None, None, set()), ("fastdds", "jazzy", {2, 3}),
])
def test_fastdds_major_from_prefix_and_distro(tmp_path, no_venv_prefix, fastdds, distro, expected):
    env = {"AMENT_PREFIX_PATH": fake_prefix(tmp_path, "ros", fastdds=fastdds)}
    if distro:
        env["ROS_DISTRO"] = distro
    assert procs.fastdds_majors(env) == expected
    names = procs.profile_variables(env)
    assert names == ((DDS,) if expected == {3} else (DDS, RTPS))


def test_jazzy_gets_the_variable_it_reads(tmp_path, no_venv_prefix):
    env = {"AMENT_PREFIX_PATH": fake_prefix(tmp_path, "jazzy", fastdds="fastrtps")}
    procs.dds_profile_env(env)
    assert env[RTPS] == env[DDS] and pathlib.Path(env[RTPS]).name == "fastdds_loopback.xml"
    # a Jazzy user who set only the new name: that file, under the name Fast DDS 2 reads
    env = {"AMENT_PREFIX_PATH": env["AMENT_PREFIX_PATH"], DDS: "/my/profile.xml"}
    procs.dds_profile_env(env)
    assert env[RTPS] == "/my/profile.xml"
    # both set by the user: both kept
    env = {"AMENT_PREFIX_PATH": env["AMENT_PREFIX_PATH"], DDS: "/a.xml", RTPS: "/b.xml"}
    procs.dds_profile_env(env)
    assert (env[DDS], env[RTPS]) == ("/a.xml", "/b.xml")


def test_kilted_never_gets_the_deprecated_variable_from_us(tmp_path, no_venv_prefix):
    prefix = fake_prefix(tmp_path, "kilted", fastdds="fastdds")
    env = procs.dds_profile_env({"AMENT_PREFIX_PATH": prefix})
    assert RTPS not in env and pathlib.Path(env[DDS]).name == "fastdds_loopback.xml"
    # a legacy user setting: moved to the name Fast DDS 3 reads, the old one dropped
    env = procs.dds_profile_env({"AMENT_PREFIX_PATH": prefix, RTPS: "/legacy.xml"})
    assert env[DDS] == "/legacy.xml" and RTPS not in env
    # an explicit profile (conftest) replaces both
    env = procs.dds_profile_env({"AMENT_PREFIX_PATH": prefix, RTPS: "/x.xml", DDS: "/y.xml"}, LOOPBACK)
    assert env == {"AMENT_PREFIX_PATH": prefix, DDS: LOOPBACK}


def test_unknown_distribution_sets_both(tmp_path, no_venv_prefix):
    env = procs.dds_profile_env({}, LOOPBACK)
    assert env[DDS] == env[RTPS] == LOOPBACK


def test_launcher_mode_imposes_no_profile(tmp_path, no_venv_prefix):
    assert procs.dds_profile_env({}, default=False) == {}


def test_ros_env_keeps_a_user_profile_when_the_package_has_none(monkeypatch, tmp_path):
    """The default is looked up only when needed: no error when the caller set a profile."""
    monkeypatch.setattr(params, "config_dirs", lambda: [tmp_path / "nowhere"])
    monkeypatch.setenv(DDS, "/my/profile.xml")
    monkeypatch.setenv(RTPS, "/my/profile.xml")
    env = procs.ros_env(7)
    assert env[DDS] == "/my/profile.xml" and env["ROS_DOMAIN_ID"] == "7"
    monkeypatch.delenv(DDS)
    monkeypatch.delenv(RTPS)
    with pytest.raises(FileNotFoundError, match="fastdds_loopback.xml"):
        procs.ros_env(7)


def test_config_is_found_through_the_ament_index(monkeypatch, tmp_path):
    """A colcon install: share/lpv_mpc_av of the AMENT_PREFIX_PATH prefix with the index marker."""
    prefix = tmp_path / "install" / "lpv_mpc_av"
    (prefix / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / "lpv_mpc_av").write_text("")
    (prefix / "share" / "lpv_mpc_av" / "config").mkdir(parents=True)
    (prefix / "share" / "lpv_mpc_av" / "config" / "only_here.yaml").write_text("x: 1\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "other") + os.pathsep + str(prefix))
    assert params.config_path("only_here.yaml") == prefix / "share" / "lpv_mpc_av" / "config" / "only_here.yaml"
    monkeypatch.delenv("AMENT_PREFIX_PATH")
    with pytest.raises(FileNotFoundError, match="only_here.yaml"):
        params.config_path("only_here.yaml")


@pytest.mark.parametrize("version, distro", [("7.1.6", "jazzy"), ("9.1.2", "kilted"), ("3.3.1", "humble"),
                                             ("99.0.0", None)])
def test_ros_distro_from_rclpy(tmp_path, no_venv_prefix, version, distro):
    env = {"AMENT_PREFIX_PATH": fake_prefix(tmp_path, "p", rclpy_version=version)}
    assert procs.ros_distro(env) == distro
    env["ROS_DISTRO"] = "rolling"
    assert procs.ros_distro(env) == "rolling"


# --- real processes (marker `ros`: they pick ROS domains) ---------------------------------------

def this_distro_is_consistent():
    """Two independent signals agree: rclpy's version and the Fast DDS files in the prefix."""
    distro, majors = procs.ros_distro(), procs.fastdds_majors()
    assert (distro, majors) in (("jazzy", {2}), ("kilted", {3})), (distro, majors)
    return distro


def test_launcher_with_only_the_new_variable_stays_on_loopback(tmp_path):
    """A node started by its installed launcher with only FASTDDS_DEFAULT_PROFILES_FILE set (what
    a Jazzy user following Kilted instructions has): every UDP socket on 127.0.0.1; and on
    Kilted no deprecation warning (the old variable is not set for Fast DDS 3)."""
    import domains
    distro = this_distro_is_consistent()
    env = procs.ros_env(domains.domain(28))
    env.pop(RTPS, None)
    env[DDS] = LOOPBACK
    exe = os.path.join(sys.prefix, "lib", "lpv_mpc_av", "reference")
    node = procs.start("reference", [exe, "--ros-args", "-p", "scenario:=ramp"], env=env, log_dir=tmp_path,
                       timeout_s=120)
    try:
        deadline = time.monotonic() + 60
        while "waypoints every" not in node.log_text() and time.monotonic() < deadline and node.poll() is None:
            time.sleep(0.1)
        assert "waypoints every" in node.log_text(), node.log_text()
        lines = [ln for ln in subprocess.run(["ss", "-uanp"], capture_output=True, text=True,
                                             timeout=10).stdout.splitlines() if f"pid={node.pid}," in ln]
        assert lines, "the node has no UDP socket"
        bad = procs.udp_sockets_outside_loopback([node.pid])
        assert not bad, f"{distro}: sockets outside loopback:\n" + "\n".join(bad)
    finally:
        assert node.stop() == 0, node.log_text()
    assert "deprecated" not in node.log_text(), node.log_text()


def test_this_process_participant_stays_on_loopback():
    """The test process's own nodes (ros_support) use conftest's environment."""
    import domains
    from ros_support import SpinningNode
    this_distro_is_consistent()
    n = SpinningNode("loopback_probe", domains.domain(29))
    try:
        time.sleep(1.0)
        assert not procs.udp_sockets_outside_loopback([os.getpid()])
    finally:
        n.close()


def test_bags_name_the_distribution_they_were_recorded_on(tmp_path):
    from test_bag_support import start, wait_for_text
    distro = this_distro_is_consistent()
    rec = start("recorder", "lpv_mpc_av.bag.recorder_node", "--output", tmp_path / "bag", log_dir=tmp_path)
    try:
        assert wait_for_text(rec, "recording to", 30), rec.log_text()
    finally:
        assert rec.stop() == 0, rec.log_text()
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["ros_distro"] == distro
