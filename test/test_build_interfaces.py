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
