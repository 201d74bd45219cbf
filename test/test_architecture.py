"""The layers (docs/architecture.md): the import contracts, the linter, module sizes, and a role
package usable on its own."""
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("av_foundation", "av_plant_sim", "reference_publisher", "lpv_mpc_controller", "lpv_mpc_av")
MAX_LINES = 450
MAX_NODE_LINES = {"lpv_mpc_controller/node.py": 350}


def _tool(name):
    path = shutil.which(name, path=str(pathlib.Path(sys.executable).parent))
    if path is None:  # `make test` installs the extra; a ROS install's colcon test may not have it
        pytest.skip(f"{name} is not installed in this environment (the lint extra: pip install -e '.[lint]')")
    return path


def test_import_contracts_hold():
    """.importlinter: application -> roles -> foundation, roles independent, the core ROS-free."""
    r = subprocess.run([_tool("lint-imports"), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout


def test_linter_passes():
    """ruff with the rules of pyproject.toml, over the package, tests and benchmarks."""
    r = subprocess.run([_tool("ruff"), "check", "--no-cache", "."], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


@pytest.mark.parametrize("module, forbidden", [
    ("av_plant_sim.plants", ("lpv_mpc_controller", "reference_publisher", "lpv_mpc_av")),
    ("reference_publisher.sampling", ("lpv_mpc_controller", "av_plant_sim", "lpv_mpc_av")),
    ("lpv_mpc_controller.core", ("av_plant_sim", "reference_publisher", "lpv_mpc_av")),
    ("av_foundation.model", ("av_plant_sim", "reference_publisher", "lpv_mpc_controller", "lpv_mpc_av", "rclpy")),
])
def test_a_role_package_imports_alone(module, forbidden):
    code = (f"import sys, {module}; print(sorted({{m.split('.')[0] for m in sys.modules}} & set({list(forbidden)!r})))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", f"importing {module} imported {r.stdout.strip()}"


def test_no_module_is_too_long():
    long = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            rel = path.relative_to(ROOT).as_posix()
            n = len(path.read_text().splitlines())
            if n > MAX_NODE_LINES.get(rel, MAX_LINES):
                long[rel] = n
    assert not long, f"modules over {MAX_LINES} lines (the controller node: 350): {long}"
