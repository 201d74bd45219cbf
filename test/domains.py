"""ROS domains of the test suite (no tests here): one block of SPAN consecutive domains from a
base the caller can set, so that two suites on one machine can be kept apart.

``LPV_MPC_TEST_DOMAIN_BASE=B`` (0 <= B <= 232 - SPAN + 1): the session's own nodes and the bag
tests use domain B (conftest sets ROS_DOMAIN_ID = B), the tests that start their own nodes use
``domain(k)`` = B + k, k = 1..SPAN - 1. Unset, conftest picks one of the blocks 1-40, 43-82,
83-122, 123-162, 163-202 (never 0 or 42, the defaults of ROS and of `lpv-mpc run`): the one with
the fewest domains in use at the start (UDP ports bound in their Fast DDS port ranges, from
`ss -uan`), the pid deciding between equals; it exports B so that child processes and every
module see the same base. Another suite that starts later can still land on the same block:
set the base to keep suites apart for sure.

Offsets in use: 1-9 test_ros_nodes, 10-20 test_ros_loop, 21 test_ros_install, 22-24
test_report_replay, 25 test_demo, 26-27 test_colcon, 28-29 test_dds_profile; 30-39 test_ros_paths,
test_plants_ros, test_ros_commands, test_ros_run_nodes and test_plant_faults (one after another,
each stopping its nodes before the next test starts, so they share the ten offsets).
"""
import os
import subprocess

SPAN = 40
MAX_DOMAIN = 232  # Fast DDS's default port mapping: 7400 + 250 * domain + offsets < 65536
ENV = "LPV_MPC_TEST_DOMAIN_BASE"


def check_base(base: int) -> int:
    if not 0 <= base <= MAX_DOMAIN - SPAN + 1:
        raise ValueError(f"{ENV}={base}: the suite needs domains {base}..{base + SPAN - 1}, "
                         f"ROS domains go up to {MAX_DOMAIN}; use 0..{MAX_DOMAIN - SPAN + 1}")
    return base


BLOCKS = (1, 43, 83, 123, 163)
PORT_BASE, DOMAIN_GAIN = 7400, 250  # Fast DDS: the ports of domain d are 7400 + 250 d + offset


def domains_in_use() -> set[int]:
    """ROS domains with a UDP port bound on this machine (any process), from `ss -uan`."""
    try:
        out = subprocess.run(["ss", "-uan"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return set()
    used = set()
    for line in out.splitlines()[1:]:
        parts = line.split()
        if len(parts) >= 4 and parts[3].rsplit(":", 1)[-1].isdigit():
            port = int(parts[3].rsplit(":", 1)[-1])
            if PORT_BASE <= port < PORT_BASE + DOMAIN_GAIN * (MAX_DOMAIN + 1):
                used.add((port - PORT_BASE) // DOMAIN_GAIN)
    return used


def default_base(pid: int | None = None, used: set[int] | None = None) -> int:
    """The block with the fewest domains in use; the pid orders blocks with equal counts."""
    pid = os.getpid() if pid is None else pid
    used = domains_in_use() if used is None else used
    order = [BLOCKS[(pid + i) % len(BLOCKS)] for i in range(len(BLOCKS))]
    return min(order, key=lambda b: len(used & set(range(b, b + SPAN))))


def worker_base(session_base: int, worker: int) -> int:
    """The base of pytest-xdist worker ``worker`` (0, 1, ...) of a session on ``session_base``:
    the worker-th block after it, among BLOCKS when the session's base is one of them (wrapping
    around), else ``worker`` spans of SPAN further on."""
    if worker < 0:
        raise ValueError(f"worker index {worker} < 0")
    if session_base in BLOCKS:
        if worker >= len(BLOCKS):
            raise ValueError(f"at most {len(BLOCKS)} test workers: the ROS domains hold {len(BLOCKS)} blocks of {SPAN}")
        return BLOCKS[(BLOCKS.index(session_base) + worker) % len(BLOCKS)]
    return check_base(session_base + worker * SPAN)


def base() -> int:
    """The session's base (conftest has put it in the environment)."""
    return check_base(int(os.environ[ENV]))


def domain(offset: int) -> int:
    """A test-local ROS domain: base + offset, offset in 1..SPAN - 1 (0 is the session's)."""
    if not 1 <= offset < SPAN:
        raise ValueError(f"domain offset {offset} is outside 1..{SPAN - 1}")
    return base() + offset
