"""The test markers (setup.cfg, test/conftest.py): a test file that needs ROS but has no ``ros``
marker, or a ``jazzy`` test without ``ros``, fails the collection with a message naming it; a
correctly marked file collects. Run as a pytest collection of a scratch suite with this suite's
conftest, helpers and setup.cfg."""
import os
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
HELPERS = ("conftest.py", "domains.py", "process_net.py")
# ROS-looking lines, spelled so that this file's own source does not look like a ROS test
ROS_IMPORT = "import " + "dom" + "ains"
RCLPY_IMPORT = "from " + "rclpy.serialization import serialize_message"


def collect(tmp_path, files: dict) -> subprocess.CompletedProcess:
    suite = tmp_path / "suite"
    (suite / "test").mkdir(parents=True)
    shutil.copy(ROOT / "setup.cfg", suite)
    for name in HELPERS:
        shutil.copy(ROOT / "test" / name, suite / "test")
    for name, text in files.items():
        (suite / "test" / name).write_text(text)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    env.pop("PYTEST_XDIST_WORKER", None)
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:xdist", "-p", "no:cacheprovider",
                           "--collect-only", "-q"], cwd=suite, env=env, capture_output=True, text=True, timeout=120)


MARKED = f"import pytest\n{ROS_IMPORT}\n\npytestmark = [pytest.mark.ros, pytest.mark.jazzy]\n\n\n" \
         "def test_marked():\n    assert domains.SPAN\n"
PER_TEST = "import pytest\n\n\n@pytest.mark.ros\ndef test_inline():\n    " + RCLPY_IMPORT + \
           "\n    assert serialize_message\n\n\ndef test_plain():\n    assert sum([1]) == 1\n"


def test_marked_files_collect(tmp_path):
    r = collect(tmp_path, {"test_a.py": MARKED, "test_b.py": PER_TEST})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "3 tests collected" in r.stdout, r.stdout


@pytest.mark.parametrize("name, text, why", [
    ("test_top.py", f"{ROS_IMPORT}\n\n\ndef test_top():\n    assert domains.SPAN\n",
     "test_top needs ROS but has no `ros` marker"),
    ("test_inner.py", "def test_inner():\n    " + RCLPY_IMPORT + "\n    assert serialize_message\n",
     "test_inner needs ROS but has no `ros` marker"),
    ("test_ros_named.py", "def test_named():\n    assert sum([1]) == 1\n",
     "test_named needs ROS but has no `ros` marker"),
    ("test_jazzy.py", "import pytest\n\n\n@pytest.mark.jazzy\ndef test_j():\n    assert sum([1]) == 1\n",
     "test_j is marked `jazzy` but not `ros`"),
])
def test_an_unmarked_ros_test_fails_the_collection(tmp_path, name, text, why):
    r = collect(tmp_path, {"test_a.py": MARKED, name: text})
    assert r.returncode == 4, r.stdout + r.stderr  # pytest's usage error
    assert f"{name}: {why}" in r.stderr and "test_a.py" not in r.stderr, r.stderr


def test_an_unknown_marker_is_refused(tmp_path):
    r = collect(tmp_path, {"test_typo.py": "import pytest\n\n\n@pytest.mark.jazy\ndef test_t():\n    pass\n"})
    assert r.returncode != 0 and "jazy" in r.stdout + r.stderr
