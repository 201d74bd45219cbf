"""Shared test setup: DDS stays on loopback, each test session gets its own block of ROS domains,
and tests that need rclpy are marked ``ros`` (``make test`` runs ``-m ros`` on Jazzy too)."""
import os
import pathlib
import re

import pytest

import domains
from process_net import no_process_outlives_its_module  # noqa: F401 - the autouse safety net
from lpv_mpc_av import procs

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROFILE = ROOT / "config" / "fastdds_loopback.xml"

# The variable(s) the Fast DDS in use reads (Kilted: FASTDDS_..., Jazzy: FASTRTPS_... as well).
procs.dds_profile_env(os.environ, PROFILE)
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ["MPLBACKEND"] = "Agg"
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
# The session's ROS domains: LPV_MPC_TEST_DOMAIN_BASE (the caller's), else the block with the
# fewest domains in use; the caller's ROS_DOMAIN_ID is not used (the suite needs a block of
# domains, see test/domains.py).
_base = os.environ.get(domains.ENV, "").strip()
os.environ[domains.ENV] = str(domains.check_base(int(_base)) if _base else domains.default_base())
# pytest-xdist: worker gwN inherits the session's base and takes the N-th block after it, so the
# workers' nodes never share a domain (test/domains.py: worker_base)
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and _worker[2:].isdigit():
    os.environ[domains.ENV] = str(domains.worker_base(int(os.environ[domains.ENV]), int(_worker[2:])))
os.environ["ROS_DOMAIN_ID"] = str(domains.base())
os.environ.pop("ROS_LOCALHOST_ONLY", None)

# A module is a ROS test module when it imports rclpy or the ROS test helpers, or picks a ROS
# domain (its name starts with test_ros, or it says so itself with pytestmark = pytest.mark.ros).
_ROS_SOURCE = re.compile(r"^\s*(?:import|from)\s+(?:rclpy|ros_support|test_bag_support|domains)\b|"
                         r"importorskip\(\"rclpy\"\)|domain_id|--domain-id|ROS_DOMAIN_ID|ros_env\(|"
                         r"run_closed_loop", re.M)
_ros_modules: dict[str, bool] = {}


def is_ros_module(path) -> bool:
    path = str(path)
    if path not in _ros_modules:
        name = os.path.basename(path)
        _ros_modules[path] = name.startswith("test_ros") or bool(_ROS_SOURCE.search(pathlib.Path(path).read_text()))
    return _ros_modules[path]


# Long ROS tests that `make test` runs on Kilted only (marker `ros_long`; the Jazzy run is
# `-m "ros and not ros_long"`): what they check of the distribution is covered on Jazzy by shorter
# tests, and they would double the Jazzy run (docs/install.md).
ROS_LONG = {
    # two lock-step runs, bags and a report: test_ros_loop and test_report_replay run the same on Jazzy
    "test_demo.py::test_demo_runs_twice_into_its_directory_and_refuses_a_foreign_one",
    # a 60 s throughput run; recording, stops and repair on Jazzy: the other test_bag_record tests
    "test_bag_record.py::test_sixty_sim_seconds_at_200hz_nothing_lost",
    # 20 s of wall-clock timing (deadline misses), a property of the machine's load, not of the distribution
    "test_ros_loop.py::test_realtime_20s_at_20hz_steps_every_tick",
    # offline analysis (rosbags, matplotlib) of two bags; that Jazzy's bags read back right is
    # test_bag_metrics_equal_the_offline_run
    "test_report_replay.py::test_report_reproduces_the_thesis_comparison_in_one_call",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if is_ros_module(item.path):
            item.add_marker(pytest.mark.ros)
        if f"{item.path.name}::{item.name}" in ROS_LONG:
            item.add_marker(pytest.mark.ros_long)


def pytest_report_header(config):
    return (f"ROS test domains {domains.base()}..{domains.base() + domains.SPAN - 1} "
            f"({domains.ENV}); ROS distribution: {procs.ros_distro() or 'unknown'}; "
            f"DDS profile in {', '.join(procs.profile_variables())}")


@pytest.fixture(scope="session")
def repo_root() -> pathlib.Path:
    return ROOT
