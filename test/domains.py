"""ROS domains of the test suite (no tests here): one block of SPAN consecutive domains from a
base the caller can set, so that two suites on one machine can be kept apart.

``LPV_MPC_TEST_DOMAIN_BASE=B`` (0 <= B <= 232 - SPAN + 1): the session's own nodes and the bag
tests use domain B (conftest sets ROS_DOMAIN_ID = B), the tests that start their own nodes use
``domain(k)`` = B + k, k = 1..SPAN - 1. Unset, conftest picks B from one of five blocks
1-40, 41-80, ..., 161-200 by the pid (the range 1..200 the suite used before, never 0 or 42),
and exports it so that child processes and every module see the same base.

Offsets in use: 1-9 test_ros_nodes, 10-20 test_ros_loop, 21 test_ros_install, 22-24
test_report_replay, 25 test_demo, 26-27 test_colcon, 28-29 test_dds_profile; 30-39 free.
"""
import os

SPAN = 40
MAX_DOMAIN = 232  # Fast DDS's default port mapping: 7400 + 250 * domain + offsets < 65536
ENV = "LPV_MPC_TEST_DOMAIN_BASE"


def check_base(base: int) -> int:
    if not 0 <= base <= MAX_DOMAIN - SPAN + 1:
        raise ValueError(f"{ENV}={base}: the suite needs domains {base}..{base + SPAN - 1}, "
                         f"ROS domains go up to {MAX_DOMAIN}; use 0..{MAX_DOMAIN - SPAN + 1}")
    return base


def default_base(pid: int | None = None) -> int:
    return 1 + SPAN * ((os.getpid() if pid is None else pid) % 5)


def base() -> int:
    """The session's base (conftest has put it in the environment)."""
    return check_base(int(os.environ[ENV]))


def domain(offset: int) -> int:
    """A test-local ROS domain: base + offset, offset in 1..SPAN - 1 (0 is the session's)."""
    if not 1 <= offset < SPAN:
        raise ValueError(f"domain offset {offset} is outside 1..{SPAN - 1}")
    return base() + offset
