"""Shared test setup: DDS stays on loopback, each test session gets its own block of ROS domains,
and a guard refuses a test file that needs ROS but lacks its ``ros`` marker (the markers are
declared in setup.cfg and set in each test file)."""
import ast
import inspect
import os
import pathlib
import re

import pytest

import domains
from process_net import no_process_outlives_its_module  # noqa: F401 - the autouse safety net
from lpv_mpc_av import procs

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROFILE = ROOT / "config" / "fastdds_loopback.xml"

# The variable(s) the Fast DDS in use reads (Kilted: FASTDDS_..., Jazzy: FASTRTPS_... as well).
procs.dds_profile_env(os.environ, PROFILE)
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ["MPLBACKEND"] = "Agg"
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
# The session's ROS domains: LPV_MPC_TEST_DOMAIN_BASE (the caller's), else the block with the
# fewest domains in use; the caller's ROS_DOMAIN_ID is not used (the suite needs a block of
# domains, see test/domains.py).
_base = os.environ.get(domains.ENV, "").strip()
os.environ[domains.ENV] = str(domains.check_base(int(_base)) if _base else domains.default_base())
# pytest-xdist: worker gwN inherits the session's base and takes the N-th block after it, so the
# workers' nodes never share a domain (test/domains.py: worker_base)
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and _worker[2:].isdigit():
    os.environ[domains.ENV] = str(domains.worker_base(int(os.environ[domains.ENV]), int(_worker[2:])))
os.environ["ROS_DOMAIN_ID"] = str(domains.base())
os.environ.pop("ROS_LOCALHOST_ONLY", None)

# Markers (setup.cfg) are explicit, in each test file: ``pytestmark = [pytest.mark.ros,
# pytest.mark.jazzy]``, or per test where a file mixes them. ``ros``: needs rclpy, ROS processes or
# the install layout. ``jazzy``: also run on Jazzy (`make test`'s second pass is ``-m jazzy``).
# ``slow``: long ROS tests that pass on Kilted only; what they check of the distribution shorter
# jazzy tests cover, and they would double the Jazzy run (measured in docs/install.md).
#
# The guard: a test that looks like it needs ROS (the regex below) but has no ``ros`` marker fails
# the collection, and so does a ``jazzy`` test without ``ros``: a new ROS test cannot run unmarked,
# and the Jazzy pass stays a subset of the ROS tests. A match in a file's top-level code (its
# imports, an importorskip, module constants) holds for every test of the file; a match inside a
# function only for that test, when it is one.
ROS_SOURCE = re.compile(r"^\s*(?:import|from)\s+(?:rclpy|ros_support|test_bag_support|domains)\b|"
                        r"importorskip\(\"rclpy\"\)|domain_id|--domain-id|ROS_DOMAIN_ID|ros_env\(|"
                        r"run_closed_loop", re.M)


def top_level_source(source: str) -> str:
    """A module's source less the bodies of its functions (decorators and signatures stay)."""
    lines = source.splitlines()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            for i in range(node.body[0].lineno - 1, node.end_lineno):
                lines[i] = ""
    return "\n".join(lines)


def file_needs_ros(path: pathlib.Path) -> bool:
    """Whether every test of a file looks like a ROS test: the file is named test_ros*, or its
    top-level code imports rclpy or the ROS test helpers, picks a ROS domain or runs the nodes."""
    return path.name.startswith("test_ros") or bool(ROS_SOURCE.search(top_level_source(path.read_text())))


def test_needs_ros(item) -> bool:
    """Whether the test function's own source looks like a ROS test."""
    try:
        return bool(ROS_SOURCE.search(inspect.getsource(item.obj)))
    except (AttributeError, OSError, TypeError):
        return False


def marker_errors(items) -> list[str]:
    """What the guard refuses, one line per test file."""
    errors: dict[pathlib.Path, list[str]] = {}
    whole_file: dict[pathlib.Path, bool] = {}
    for item in items:
        path = pathlib.Path(item.path)
        if path not in whole_file:
            whole_file[path] = file_needs_ros(path)
        ros = item.get_closest_marker("ros") is not None
        why = None
        if not ros and (whole_file[path] or test_needs_ros(item)):
            why = f"{item.originalname} needs ROS but has no `ros` marker"
        elif item.get_closest_marker("jazzy") is not None and not ros:
            why = f"{item.originalname} is marked `jazzy` but not `ros`"
        if why and why not in errors.setdefault(path, []):
            errors[path].append(why)
    return [f"{path.name}: {'; '.join(why)}" for path, why in errors.items() if why]


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    errors = marker_errors(items)
    if errors:
        raise pytest.UsageError("test markers (test/conftest.py): put `pytestmark = [pytest.mark.ros, "
                                "pytest.mark.jazzy]` (or `ros` alone, `slow`) in these files:\n  "
                                + "\n  ".join(errors))


def pytest_report_header(config):
    return (f"ROS test domains {domains.base()}..{domains.base() + domains.SPAN - 1} "
            f"({domains.ENV}); ROS distribution: {procs.ros_distro() or 'unknown'}; "
            f"DDS profile in {', '.join(procs.profile_variables())}")


@pytest.fixture(scope="session")
def repo_root() -> pathlib.Path:
    return ROOT
