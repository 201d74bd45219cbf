"""lpv_mpc_av.tools.build_interfaces on this venv (which `make venv` built the packages into).

- a second run builds nothing: each package is up to date (its stamp) or provided elsewhere;
- a package that the prefix's Python imports from elsewhere (a distribution, a workspace on
  PYTHONPATH) is used as it is, not built;
- the installed packages are where docs/commands.md says: the ament index, share/<pkg>/msg,
  the libraries in lib/, the Python package in site-packages;
- a prefix without a Python is a clear error.
"""
import os
import pathlib
import subprocess
import sys

import pytest

from lpv_mpc_av.tools import build_interfaces as B

PREFIX = pathlib.Path(sys.prefix)


def run_tool(*args, env_extra=None, timeout=120):
    env = dict(os.environ)
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-m", "lpv_mpc_av.tools.build_interfaces", *args],
                          capture_output=True, text=True, timeout=timeout, env=env)


def test_second_run_builds_nothing():
    r = run_tool(str(PREFIX))
    assert r.returncode == 0, r.stdout + r.stderr
    for pkg in B.PACKAGES:
        line = next(ln for ln in r.stdout.splitlines() if f"] {pkg}:" in ln)
        assert "up to date" in line or "provided by" in line, r.stdout
    assert "built and installed" not in r.stdout


def test_package_importable_elsewhere_is_not_built(tmp_path):
    pkg = tmp_path / "ackermann_msgs"
    (pkg / "msg").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "msg" / "__init__.py").write_text("")
    r = run_tool(str(PREFIX), "--packages", "ackermann_msgs", "--force",
                 env_extra={"PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])})
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"ackermann_msgs: provided by {pkg}; not building it" in r.stdout
    assert "built and installed" not in r.stdout


def test_installed_layout():
    for pkg in B.PACKAGES:
        where = B.probe(PREFIX, [pkg])["pkgs"][pkg]
        assert where, f"{pkg} is not importable: python -m lpv_mpc_av.tools.build_interfaces {PREFIX}"
        if not B._is_under(where, PREFIX):
            pytest.skip(f"{pkg} comes from {where} (a ROS install), not built here")
        assert (PREFIX / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
        assert (PREFIX / "share" / pkg / "package.xml").is_file()
        assert list((PREFIX / "share" / pkg / "msg").glob("*.msg"))
        assert list((PREFIX / "lib").glob(f"lib{pkg}__rosidl_typesupport_fastrtps_c.so"))
        assert list((PREFIX / "lib").glob(f"lib{pkg}__rosidl_typesupport_introspection_c.so"))
        assert B.stamp_path(PREFIX, pkg).read_text().strip() == B.source_hash(B.interfaces_dir() / pkg, PREFIX)


def test_prefix_without_python_is_an_error(tmp_path):
    r = run_tool(str(tmp_path))
    assert r.returncode == 1
    assert f"{tmp_path} is not a Python prefix" in r.stdout


# RIHS01 type hashes of the published packages (ros-drivers/ackermann_msgs 2.0.2,
# autowarefoundation/autoware_msgs 1.12.0), computed from their .msg files: the hash is what
# ROS 2 (Jazzy and later) compares between publishers and subscribers of a topic.
PUBLISHED_HASHES = {
    "ackermann_msgs/msg/AckermannDrive": "RIHS01_acf287a224a947dd1b0b87d6d76cdb73f497b0237b8fc73be2173b2ebbb82c99",
    "ackermann_msgs/msg/AckermannDriveStamped":
        "RIHS01_48ca7612a08d3bb72744fd98b71b7cf2ea24c6ad50fa4e1aa0bbad963c90d8cf",
    "autoware_control_msgs/msg/Lateral": "RIHS01_94d39634041a92db4e460dae93def564fbeb89142e9c64f9c2ed540a182935a1",
    "autoware_control_msgs/msg/Longitudinal":
        "RIHS01_4ac4a6b5085ee6bb12067b763568abbf68ec3f2baf64b49e1da360aa6413edc1",
    "autoware_control_msgs/msg/Control": "RIHS01_7818be59aa790ebb777db06e55a2c15e3756de4cc35c80b1e8271afc5bab2e9d",
    "autoware_control_msgs/msg/ControlHorizon":
        "RIHS01_a7bdd2d498405879ecb8dc29c8a9843caec27f97275a4429c9cea8ce0ea76bcb",
}


@pytest.mark.parametrize("msgtype", sorted(PUBLISHED_HASHES))
def test_type_hashes_equal_the_published_packages(msgtype):
    """Our .msg files are wire- and hash-compatible with the real packages: the hash rosidl
    generated at install time, and the one rosbags computes from our .msg file, both match."""
    import json

    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    pkg, _, name = msgtype.split("/")
    store = get_typestore(Stores.ROS2_KILTED)
    src = B.interfaces_dir()
    for f in sorted(src.glob("*/msg/*.msg")):
        store.register(get_types_from_msg(f.read_text(), f"{f.parents[1].name}/msg/{f.stem}"))
    assert store.hash_rihs01(msgtype) == PUBLISHED_HASHES[msgtype]
    generated = PREFIX / "share" / pkg / "msg" / f"{name}.json"
    if not B._is_under(B.probe(PREFIX, [pkg])["pkgs"][pkg] or "/", PREFIX):
        pytest.skip(f"{pkg} is not built here")
    hashes = {h["type_name"]: h["hash_string"] for h in json.loads(generated.read_text())["type_hashes"]}
    assert hashes[msgtype] == PUBLISHED_HASHES[msgtype]
