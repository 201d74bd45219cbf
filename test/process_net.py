"""The suite's safety net for processes: a process a test file started through
lpv_mpc_av.procs and left running (a failed assertion before its stop, say) is stopped when the
file is done, and the file gets an error naming it, instead of a node living on in a ROS domain
later tests use. conftest.py imports the fixture; ``-p process_net`` loads it into any session."""
import pytest

from lpv_mpc_av import procs


@pytest.fixture(scope="module", autouse=True)
def no_process_outlives_its_module():
    """Module scoped and autouse: set up before and torn down after the file's own fixtures, so a
    module fixture's processes are stopped by their fixture first."""
    mark = procs.started_count()
    yield
    left = procs.running_since(mark)
    for p in left:
        p.stop(grace_s=2.0)
    if left:
        pytest.fail("left running by this test file, stopped now: " + ", ".join(
            f"{p.name} (pid {p.pid}, log {p.log_path})" for p in left), pytrace=False)
