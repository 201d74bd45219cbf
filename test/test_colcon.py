"""The ROS way: `colcon build` (with and without --symlink-install) of a copy of the package in a
temporary workspace, then everything from install/ after `source install/setup.bash`:
`controller --help`, `lpv-mpc` on the PATH, config files and the DDS profile found in the
install's share directory (not in the source tree of this checkout or in the venv), and a real
`reference` node that starts, logs its first line and publishes, with every UDP socket on loopback.

colcon is colcon-common-extensions from PyPI (setup.py's test extra), run by this interpreter, so
the install uses the same Python and ROS wheels (or ROS install) as the rest of the suite.
"""
import os
import pathlib
import shutil
import subprocess
import sys
import threading
import time

import pytest

import domains
from lpv_mpc_av import procs

rclpy = pytest.importorskip("rclpy")
from ros_support import SpinningNode  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

ROOT = pathlib.Path(__file__).resolve().parents[1]
COLCON = pathlib.Path(sys.prefix) / "bin" / "colcon"
IGNORE = shutil.ignore_patterns(".git", ".venv*", "out", "build", "install", "log", "*.egg-info",
                                ".pytest_cache", "__pycache__", "*.pyc")


def workspace_env(ws: pathlib.Path, dom: int) -> dict:
    env = procs.ros_env(dom)
    env["COLCON_HOME"] = str(ws / ".colcon")  # no user defaults or mixins
    # the launcher sees only what the install's setup script puts in the environment
    for var in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "PYTHONPATH"):
        env.pop(var, None)
    return env


def in_workspace(ws, script, env, timeout=120):
    """Run ``script`` in bash after sourcing install/setup.bash."""
    return subprocess.run(["bash", "-c", f'source "{ws}/install/setup.bash" && {script}'], cwd=ws, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module", params=["copy", "symlink"])
def workspace(request, tmp_path_factory):
    if not COLCON.is_file():
        pytest.fail(f"{COLCON} missing: colcon-common-extensions is in setup.py's test extra (make venv)")
    mode = request.param
    ws = tmp_path_factory.mktemp(f"colcon_{mode}")
    shutil.copytree(ROOT, ws / "src" / "lpv_mpc_av", ignore=IGNORE, symlinks=True)
    dom = domains.domain(26 if mode == "copy" else 27)
    env = workspace_env(ws, dom)
    cmd = [str(COLCON), "build", "--event-handlers", "console_cohesion+", "desktop_notification-"]
    if mode == "symlink":
        cmd.append("--symlink-install")
    r = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"{' '.join(cmd)} failed:\n{r.stdout}\n{r.stderr}"
    return mode, ws, env, dom


def test_controller_help_from_install(workspace):
    mode, ws, env, _ = workspace
    exe = ws / "install" / "lpv_mpc_av" / "lib" / "lpv_mpc_av" / "controller"
    assert exe.is_file() and os.access(exe, os.X_OK), exe
    r = in_workspace(ws, f'"{exe}" --help', env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "usage" in (r.stdout + r.stderr).lower()


def test_lpv_mpc_is_on_the_path(workspace):
    mode, ws, env, _ = workspace
    r = in_workspace(ws, 'command -v lpv-mpc && lpv-mpc --help', env)
    assert r.returncode == 0, r.stdout + r.stderr
    first = r.stdout.splitlines()[0]
    assert pathlib.Path(first).parent == ws / "install" / "lpv_mpc_av" / "bin", first
    assert "sim" in r.stdout and "run" in r.stdout


def test_code_config_and_profile_come_from_the_workspace(workspace):
    """Python, config/ and the loopback profile of the colcon install, never this checkout's."""
    mode, ws, env, _ = workspace
    env = {k: v for k, v in env.items() if not k.endswith("_DEFAULT_PROFILES_FILE")}
    probe = ("import lpv_mpc_av, av_foundation.params as P, lpv_mpc_av.procs as pr; "
             "print(lpv_mpc_av.__file__); print(P.config_path('controller.yaml')); "
             "print(pr.default_profile()); print(pr.ros_env()['FASTDDS_DEFAULT_PROFILES_FILE'])")
    r = in_workspace(ws, f'"{sys.executable}" -c "{probe}"', env)
    assert r.returncode == 0, r.stdout + r.stderr
    paths = [pathlib.Path(p).resolve() for p in r.stdout.split()]
    for p in paths:
        assert ws.resolve() in p.parents, f"{p} is not in the workspace {ws}"
    if mode == "copy":  # installed files: from share/lpv_mpc_av through the ament index
        share = (ws / "install" / "lpv_mpc_av" / "share" / "lpv_mpc_av").resolve()
        assert paths[1] == share / "config" / "controller.yaml"
        assert paths[2] == paths[3] == share / "config" / "fastdds_loopback.xml"


class FullPathListener(SpinningNode):
    def setup(self):
        from nav_msgs.msg import Path
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.got = threading.Event()
        self.poses = 0
        # a reference node alone streams its windows anchored at the current time (the full path
        # follows once a plant has fixed t0 on vehicle/start)
        self.node.create_subscription(Path, "/reference/path", self._on_path, latched)

    def _on_path(self, msg):
        self.poses = len(msg.poses)
        self.got.set()


def test_node_from_install_starts_publishes_and_stays_on_loopback(workspace, tmp_path):
    mode, ws, env, dom = workspace
    exe = ws / "install" / "lpv_mpc_av" / "lib" / "lpv_mpc_av" / "reference"
    script = f'source "{ws}/install/setup.bash" && exec "{exe}" --ros-args -p scenario:=ramp'
    node = procs.start("reference", ["bash", "-c", script], env=env, log_dir=tmp_path, timeout_s=120, cwd=str(ws))
    listener = FullPathListener("colcon_probe", dom)
    try:
        assert listener.got.wait(60), "no /reference/path from the installed node:\n" + node.log_text()
        assert listener.poses > 50  # a 4 s window of 0.05 s waypoints
        deadline = time.monotonic() + 30
        while "waypoints every" not in node.log_text() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "waypoints every" in node.log_text(), node.log_text()
        bad = procs.udp_sockets_outside_loopback([node.pid])
        assert not bad, "sockets outside loopback:\n" + "\n".join(bad)
    finally:
        listener.close()
        code = node.stop()
    assert code == 0, node.log_text()
    assert "Traceback" not in node.log_text(), node.log_text()
