"""The install layout `ros2 run` / `ros2 launch` expect (made by `make test`'s install step):
ament index marker, package.xml, config/ and launch/ under share/lpv_mpc_av, and one
executable per node under lib/lpv_mpc_av, each of which starts (``--help`` exits 0; the
nodes' SIGINT/SIGTERM behaviour is covered in test_ros_nodes.py through these launchers).
"""
import os
import py_compile
import subprocess
import sys

import pytest

import domains

from lpv_mpc_av import procs

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

PREFIX = sys.prefix
SHARE = os.path.join(PREFIX, "share", "lpv_mpc_av")
EXECUTABLES = ("plant", "reference", "controller", "recorder", "player")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_ament_index_and_share():
    assert os.path.isfile(os.path.join(PREFIX, "share", "ament_index", "resource_index", "packages", "lpv_mpc_av"))
    assert os.path.isfile(os.path.join(SHARE, "package.xml"))
    for name in ("controller.yaml", "plant.yaml", "reference.yaml", "fastdds_loopback.xml"):
        assert os.path.isfile(os.path.join(SHARE, "config", name)), name
    assert os.path.isfile(os.path.join(SHARE, "launch", "sim.launch.py"))
    # the installed copies are the current ones
    for rel in ("config/reference.yaml", "launch/sim.launch.py", "package.xml"):
        with open(os.path.join(ROOT, rel)) as a, open(os.path.join(SHARE, rel)) as b:
            assert a.read() == b.read(), f"installed {rel} is stale: run `make venv`"


@pytest.mark.parametrize("name", EXECUTABLES)
def test_executable_starts(name):
    exe = os.path.join(PREFIX, "lib", "lpv_mpc_av", name)
    assert os.path.isfile(exe) and os.access(exe, os.X_OK), exe
    r = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60, env=procs.ros_env(domains.domain(21)))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "usage" in (r.stdout + r.stderr).lower()


def test_launch_file_compiles():
    py_compile.compile(os.path.join(ROOT, "launch", "sim.launch.py"), doraise=True)


def test_launch_description():
    path = os.path.join(ROOT, "launch", "sim.launch.py")
    try:
        import launch_ros  # noqa: F401
    except ImportError:
        pytest.skip("launch_ros is not installable from PyPI here: the launch file is only compiled")
    import importlib.util
    spec = importlib.util.spec_from_file_location("sim_launch", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.generate_launch_description().entities
