"""The safety net of test/process_net.py: a process a test file leaves running is stopped and
reported; one it stopped, or one a module fixture stops at its teardown, is not."""
import os
import re
import subprocess
import sys
import textwrap

from lpv_mpc_av import procs

HERE = os.path.dirname(os.path.abspath(__file__))
SLEEPER = [sys.executable, "-c", "import time; time.sleep(120)"]


def test_running_since_lists_what_is_still_running(tmp_path):
    mark = procs.started_count()
    p = procs.start("sleeper", SLEEPER, env=dict(os.environ), log_dir=tmp_path, timeout_s=60)
    q = procs.start("quick", [sys.executable, "-c", "pass"], env=dict(os.environ), log_dir=tmp_path, timeout_s=60)
    q.popen.wait(timeout=60)
    try:
        assert procs.running_since(mark) == [p]
        assert procs.running_since(procs.started_count()) == []
    finally:
        p.stop(grace_s=1.0)
    assert procs.running_since(mark) == []


def child_session(tmp_path, body):
    (tmp_path / "test_child.py").write_text(textwrap.dedent(body))
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_XDIST")}
    env["PYTHONPATH"] = os.pathsep.join([HERE, env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "process_net", "-p", "no:cacheprovider", "-q",
                           f"--rootdir={tmp_path}", str(tmp_path / "test_child.py")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)


def test_a_process_left_running_is_stopped_and_reported(tmp_path):
    r = child_session(tmp_path, f"""
        import os, sys
        import pytest
        from lpv_mpc_av import procs

        @pytest.fixture(scope="module")
        def kept():
            p = procs.start("kept", {SLEEPER!r}, env=dict(os.environ), timeout_s=60)
            yield p
            p.stop(grace_s=1.0)  # a module fixture that stops its process is fine

        def test_leaks(kept):
            procs.start("leaked", {SLEEPER!r}, env=dict(os.environ), timeout_s=60)
    """)
    out = r.stdout + r.stderr
    assert r.returncode != 0 and "1 passed, 1 error" in out, out
    m = re.search(r"left running by this test file, stopped now: leaked \(pid (\d+)", out)
    assert m and "kept (pid" not in out, out
    pid = int(m.group(1))
    try:  # stopped: gone, or at most a zombie of the ended child session
        os.kill(pid, 0)
        with open(f"/proc/{pid}/stat") as fh:
            assert fh.read().split()[2] == "Z"
    except (ProcessLookupError, FileNotFoundError):
        pass
