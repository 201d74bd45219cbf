"""The suite's ROS domains (test/domains.py): one block from a base the caller can set."""
import os
import subprocess
import sys

import pytest

import domains

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_session_uses_the_block():
    b = domains.base()
    assert os.environ["ROS_DOMAIN_ID"] == str(b)
    assert [domains.domain(k) for k in (1, domains.SPAN - 1)] == [b + 1, b + domains.SPAN - 1]
    for bad in (0, domains.SPAN, -1):
        with pytest.raises(ValueError):
            domains.domain(bad)


def test_bad_bases_are_refused():
    for bad in (-1, domains.MAX_DOMAIN - domains.SPAN + 2, 232):
        with pytest.raises(ValueError, match="LPV_MPC_TEST_DOMAIN_BASE"):
            domains.check_base(bad)
    assert domains.check_base(0) == 0 and domains.check_base(193) == 193


def test_default_base_avoids_busy_blocks():
    # every block but 83-122 has a domain in use: that one, whatever the pid
    busy = {5, 50, 130, 170}
    assert {domains.default_base(pid, busy) for pid in range(10)} == {83}
    # nothing in use: the pid spreads sessions over the blocks, none containing 0 or 42
    picks = {domains.default_base(pid, set()) for pid in range(10)}
    assert picks == set(domains.BLOCKS)
    assert all(not {0, 42} & set(range(b, b + domains.SPAN)) for b in picks)


def test_caller_sets_the_base(tmp_path):
    """A child pytest session with LPV_MPC_TEST_DOMAIN_BASE: its header names the block, and
    this very test file sees the base in the child."""
    # a session of its own, not an xdist worker (this test may run in one: its variables are inherited)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_XDIST")}
    env["LPV_MPC_TEST_DOMAIN_BASE"] = "150"
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", f"--rootdir={ROOT}",
                        os.path.join(ROOT, "test", "test_domains.py::test_session_uses_the_block")],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ROS test domains 150..189" in r.stdout, r.stdout
    env["LPV_MPC_TEST_DOMAIN_BASE"] = "200"
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", f"--rootdir={ROOT}",
                        os.path.join(ROOT, "test", "test_domains.py::test_session_uses_the_block")],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "LPV_MPC_TEST_DOMAIN_BASE=200" in r.stdout + r.stderr


def test_xdist_workers_get_disjoint_blocks():
    for b in domains.BLOCKS:
        bases = [domains.worker_base(b, w) for w in range(len(domains.BLOCKS))]
        assert bases[0] == b and sorted(bases) == sorted(domains.BLOCKS)
    # a caller's own base: whole spans further on, refused past the last domain
    assert domains.worker_base(7, 1) == 7 + domains.SPAN
    with pytest.raises(ValueError):
        domains.worker_base(150, 2)
    with pytest.raises(ValueError):
        domains.worker_base(1, len(domains.BLOCKS))
