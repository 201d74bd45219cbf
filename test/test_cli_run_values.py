"""`lpv-mpc run` checks its values before it starts a process: one line on stderr and exit 2.
(Marked ros: it names ROS options; it starts no process, every case is refused first.)"""
import pytest

from test_cli_values import one_line

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]


@pytest.mark.parametrize("argv, words", [
    (["--duration", "inf"], ["--duration"]),
    (["--domain-id", "-1"], ["0..232"]),
    (["--domain-id", "300"], ["0..232"]),
    (["--timeout", "-5"], ["--timeout"]),
    (["--timeout", "nan"], ["--timeout"]),
    (["--start-timeout", "0"], ["--start-timeout"]),
])
def test_run_refuses(argv, words, tmp_path, capsys):
    one_line(capsys, ["run", "--scenario", "ramp", "--out", str(tmp_path / "r"), *argv], "run", *words)
    assert not (tmp_path / "r").exists()
