"""package.xml declares what the code uses, with keys that rosdep can resolve.

- every dependency key of package.xml exists in ros/rosdistro: the ROS packages are released for
  Jazzy and Kilted, the others are rosdep keys (test/data/rosdistro_keys.txt, a snapshot made by
  test/data/rosdistro_keys.py; its first line names the rosdistro commit);
- every third-party module the package imports (sources and launch file) is declared: a ROS
  package in package.xml, a PyPI distribution in setup.py, and that one in package.xml through its
  rosdep key or, where rosdistro has none, in the pip step of docs/install.md;
- no ROS package is declared that nothing imports.
No network: the key lists are read from the snapshot.
"""
import ast
import pathlib
import re
import sys
import xml.etree.ElementTree as ET

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SOURCES = ("av_foundation", "av_plant_sim", "reference_publisher", "lpv_mpc_controller", "lpv_mpc_av", "launch")
OWN = {"av_foundation", "av_plant_sim", "reference_publisher", "lpv_mpc_controller", "lpv_mpc_av"}

# PyPI distribution -> rosdep key (checked in rosdep/python.yaml at the snapshot's commit)
PYPI_KEY = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "numba": "python3-numba",
    "PyYAML": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm",
    "rosbags": "python3-rosbags-pip",
    "mcap-ros2-support": "mcap-ros2-support",
    "pytest": "python3-pytest",
    "pytest-timeout": "python3-pytest-timeout",
    "pytest-xdist": "python3-pytest-xdist",
    "hypothesis": "python3-hypothesis",
    "colcon-common-extensions": "python3-colcon-common-extensions",
}
# PyPI distributions without any rosdep key (nor a python3-X / python3-X-pip spelling of one):
# installed with pip on a ROS install, as docs/install.md says.
PIP_ONLY = ("osqp", "daqp", "mcap", "zstandard", "lz4", "commonroad-vehicle-models")
# imported module -> PyPI distribution, where the names differ or the module is ours to map
MODULE_DIST = {"yaml": "PyYAML", "mcap_ros2": "mcap-ros2-support", "distributed": "dask",
               "vehiclemodels": "commonroad-vehicle-models",
               "dask": "dask"}
OPTIONAL = {"dask"}  # extra `dask` (PSO on a cluster): not a dependency of the ROS package
# system tools the tests call, declared as test_depend
SYSTEM_TOOLS = {"iproute2"}  # ss: lpv_mpc_av.procs.udp_sockets_outside_loopback


def snapshot() -> dict[str, set[str]]:
    sections, current = {}, None
    for line in (ROOT / "test" / "data" / "rosdistro_keys.txt").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        if line.startswith("["):
            current = sections.setdefault(line.strip("[]"), set())
        else:
            current.add(line.strip())
    return sections


def manifest() -> dict[str, list[str]]:
    root = ET.parse(ROOT / "package.xml").getroot()
    deps = {}
    for tag in ("depend", "build_depend", "exec_depend", "test_depend", "build_export_depend"):
        deps[tag] = [e.text.strip() for e in root.findall(tag)]
    return deps


def setup_requirements() -> tuple[list[str], dict[str, list[str]]]:
    """install_requires and extras_require of setup.py, read from its AST (no setup() call)."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    kw = {k.arg: k.value for k in call.keywords}
    install = [ast.literal_eval(e) for e in kw["install_requires"].elts]
    extras = {}
    for key, value in zip(kw["extras_require"].keys, kw["extras_require"].values):
        name = ast.literal_eval(key)
        extras[name] = [ast.literal_eval(e) for e in value.elts] if isinstance(value, ast.List) else []
    return install, extras


def dist_name(requirement: str) -> str:
    return re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0]


def imported_modules() -> dict[str, str]:
    """top-level module -> one file importing it (absolute imports of the package's sources)."""
    found = {}
    for pkg in SOURCES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    found.setdefault(name.split(".")[0], str(path.relative_to(ROOT)))
    return found


def test_snapshot_is_the_rosdistro_key_list():
    keys = snapshot()
    first = (ROOT / "test" / "data" / "rosdistro_keys.txt").read_text().splitlines()[0]
    assert re.search(r"ros/rosdistro at [0-9a-f]{40}", first), first
    # well-known keys of each section, so that an emptied or truncated file cannot pass
    assert {"python3-numpy", "python3-pytest", "iproute2", "python3-rosbags-pip"} <= keys["rosdep"]
    assert {"rclpy", "nav_msgs", "launch_ros", "ament_index_python"} <= keys["ros"]
    assert len(keys["rosdep"]) > 2000 and len(keys["ros"]) > 1000


def test_every_package_xml_key_exists_in_rosdistro():
    keys = snapshot()
    known = keys["rosdep"] | keys["ros"]
    missing = sorted({k for deps in manifest().values() for k in deps} - known)
    assert not missing, (f"package.xml keys that rosdep cannot resolve (not in rosdistro's "
                         f"rosdep/*.yaml, or not released for Jazzy and Kilted): {missing}")


def test_pip_only_packages_really_have_no_key():
    """If rosdistro gains a key for one of them (after re-making the snapshot), use it."""
    keys = snapshot()["rosdep"]
    for dist in PIP_ONLY:
        low = dist.lower()
        spellings = {f"python3-{low}", f"python3-{low}-pip"}
        if dist != "lz4":  # base.yaml's `lz4` is the command-line tool, not the Python binding
            spellings.add(low)
        assert not spellings & keys, dist


def test_every_python_requirement_is_declared_in_package_xml():
    install, extras = setup_requirements()
    deps = manifest()
    exec_keys = set(deps["exec_depend"]) | set(deps["depend"])
    test_keys = set(deps["test_depend"]) | set(deps["depend"])
    for req in install:
        dist = dist_name(req)
        if dist in PIP_ONLY:
            continue
        assert dist in PYPI_KEY, f"{dist}: add its rosdep key to PYPI_KEY (or to PIP_ONLY if rosdistro has none)"
        assert PYPI_KEY[dist] in exec_keys, f"{dist}: <exec_depend>{PYPI_KEY[dist]}</exec_depend> missing"
    for req in extras.get("test", []):
        dist = dist_name(req)
        if dist in PIP_ONLY:
            continue
        assert dist in PYPI_KEY and PYPI_KEY[dist] in test_keys, f"test extra {dist}: no <test_depend>"
    declared = {PYPI_KEY[dist_name(r)] for r in install + extras.get("test", []) if dist_name(r) in PYPI_KEY}
    non_ros = {k for k in exec_keys | test_keys if k not in snapshot()["ros"]}
    assert non_ros - declared - SYSTEM_TOOLS == set(), "package.xml keys that setup.py does not require"


def test_pip_step_is_documented():
    doc = (ROOT / "docs" / "install.md").read_text()
    lines = [ln for ln in doc.splitlines() if "pip install" in ln and all(d in ln.split() for d in PIP_ONLY)]
    assert lines, f"docs/install.md must give the pip step for {PIP_ONLY} (no rosdep key)"


def test_every_import_is_declared():
    install, extras = setup_requirements()
    dists = {dist_name(r) for r in install} | {dist_name(r) for r in extras.get("dask", [])}
    deps = manifest()
    ros_keys = set(deps["exec_depend"]) | set(deps["depend"])
    ros_released = snapshot()["ros"]
    undeclared = []
    for module, where in sorted(imported_modules().items()):
        if module in OWN or module in sys.stdlib_module_names or module == "__future__":
            continue
        if module in ros_released:
            if module not in ros_keys:
                undeclared.append(f"{module} ({where}): <exec_depend>{module}</exec_depend>")
            continue
        dist = MODULE_DIST.get(module, module)
        if dist not in dists:
            undeclared.append(f"{module} ({where}): not in setup.py's install_requires")
        elif dist not in OPTIONAL and dist not in PIP_ONLY and PYPI_KEY.get(dist) not in ros_keys:
            undeclared.append(f"{module} ({where}): its rosdep key is not in package.xml")
    assert not undeclared, "imported but not declared:\n" + "\n".join(undeclared)


def test_no_ros_package_is_declared_unused():
    used = set(imported_modules())
    ros_released = snapshot()["ros"]
    deps = manifest()
    unused = [k for k in deps["exec_depend"] + deps["depend"] if k in ros_released and k not in used]
    assert not unused, f"declared in package.xml, imported nowhere: {unused}"


@pytest.mark.parametrize("name", ["requirements-ros.txt", "requirements-ros-jazzy.txt"])
def test_wheel_lists_cover_the_imported_ros_packages(name):
    """The PyPI wheel lists (no ROS install) bring every ROS Python package the nodes import."""
    prefix = "ros-jazzy-" if "jazzy" in name else "ros-"
    wheels = {ln.strip() for ln in (ROOT / name).read_text().splitlines() if ln.strip() and not ln.startswith("#")}
    deps = manifest()["exec_depend"]
    # launch/launch_ros have no wheels (docs/install.md); the interfaces below come with rclpy
    with_rclpy = {"builtin_interfaces", "rcl_interfaces", "ament_index_python", "launch", "launch_ros"}
    for key in deps:
        if key in snapshot()["ros"] and key not in with_rclpy:
            assert prefix + key.replace("_", "-") in wheels, f"{name}: {key} has no wheel listed"
