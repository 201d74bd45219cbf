"""Every command-line value is checked before work starts: one line on stderr and exit 2, no
traceback; `sim` and `compare` exit 3 for a failed run, as `run` does."""
import pytest

from lpv_mpc_av import cli


def one_line(capsys, argv, prog, *words, rc=2):
    got = cli.main(argv)
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert got == rc, err
    assert len(err) == 1 and err[0].startswith(f"lpv-mpc {prog}: error"), err
    assert "Traceback" not in err[0]
    for w in words:
        assert w in err[0], (w, err[0])


@pytest.mark.parametrize("argv, words", [
    (["--duration", "nan"], ["--duration"]),
    (["--duration", "-1"], ["--duration"]),
    (["--controllers", ""], ["--controllers"]),
    (["--controllers", "lpv,nope"], ["unknown: nope"]),
    (["--controllers", "lpv,lpv"], ["distinct"]),
])
def test_compare_refuses(argv, words, capsys):
    one_line(capsys, ["compare", "--scenario", "ramp", *argv], "compare", *words)


@pytest.mark.parametrize("argv, words", [
    (["--workers", "-1"], ["--workers"]),
    (["--workers", "0"], ["--workers"]),
    (["--duration", "0"], ["--duration"]),
    (["--duration", "inf"], ["--duration"]),
])
def test_tune_refuses(argv, words, tmp_path, capsys):
    one_line(capsys, ["tune", "--scenario", "ramp", "--out", str(tmp_path / "t"), *argv], "tune", *words)
    assert not (tmp_path / "t").exists()


def test_tune_resume_of_a_missing_or_empty_directory_is_an_error(tmp_path, capsys):
    one_line(capsys, ["tune", "--scenario", "ramp", "--resume", str(tmp_path / "missing")], "tune", "no such directory")
    (tmp_path / "empty").mkdir()
    one_line(capsys, ["tune", "--scenario", "ramp", "--resume", str(tmp_path / "empty")], "tune", "no checkpoint")
    assert list((tmp_path / "empty").iterdir()) == []


@pytest.mark.parametrize("content", [bytes(range(256)), b"x: " + b"[" * 5000 + b"]" * 5000])
def test_sim_plant_params_binary_or_deeply_nested(content, tmp_path, capsys):
    f = tmp_path / "p.yaml"
    f.write_bytes(content)
    one_line(capsys, ["sim", "--plant", "pacejka", "--plant-params", str(f), "--preset", "default", "--duration", "1",
                      "--out", str(tmp_path / "o")], "sim", "p.yaml")


def test_a_csv_with_a_byte_order_mark_is_read(tmp_path, capsys):
    f = tmp_path / "p.csv"
    rows = ["X,Y"] + [f"{10.0 * i},{0.0}" for i in range(30)]
    f.write_bytes(b"\xef\xbb\xbf" + "\n".join(rows).encode())
    assert cli.main(["sim", "--scenario", str(f), "--duration", "2", "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "metrics.json").exists()


def test_sim_and_compare_exit_3_for_a_failed_run(tmp_path, capsys):
    """The thesis's linear MPC is lost after the U-turn: the run stops 100 m off, a failed run."""
    assert cli.main(["sim", "--scenario", "u_shape", "--controller", "lti", "--out", str(tmp_path / "o")]) == 3
    err = capsys.readouterr().err
    assert "the run failed: diverged" in err and "Traceback" not in err
    assert (tmp_path / "o" / "metrics.json").exists()  # the data of the failed run is kept
    assert cli.main(["compare", "--scenario", "u_shape", "--controllers", "lpv,lti"]) == 3
    assert "failed runs: lti (exit 3)" in capsys.readouterr().err  # lpv completes
