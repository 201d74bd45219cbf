"""`lpv-mpc sim` on bad input: one line naming the problem on stderr and exit code 2, no traceback."""
import pytest

from lpv_mpc_av import cli

WEIGHTS = {
    "string": "controller:\n  ros__parameters:\n    q_diag: \"abc\"\n    r_diag: [1, 2]\n",
    "scalar": "controller:\n  ros__parameters:\n    q_diag: 5\n    r_diag: [1, 2]\n",
    "null": "controller:\n  ros__parameters:\n    q_diag: null\n    r_diag: [1, 2]\n",
    "yaml binary": "controller:\n  ros__parameters:\n    q_diag: [1, 1, 1, 1, 1, 1]\n    r_diag: !!binary aGVsbG8=\n",
    "strings in the list": "controller:\n  ros__parameters:\n    q_diag: [a, b, c, d, e, f]\n    r_diag: [1, 2]\n",
}


def run_sim(capsys, *args, out=True, tmp_path=None):
    argv = ["sim", "--scenario", "ramp", "--duration", "1", *args]
    if out:
        argv += ["--out", str(tmp_path / "out")]
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err


def one_line_error(rc, err, *words):
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("lpv-mpc sim: error: "), err
    assert "Traceback" not in err[0]
    for w in words:
        assert w in err[0], (w, err[0])


@pytest.mark.parametrize("kind", sorted(WEIGHTS))
def test_weights_of_the_wrong_type(kind, tmp_path, capsys):
    f = tmp_path / "w.yaml"
    f.write_text(WEIGHTS[kind])
    one_line_error(*run_sim(capsys, "--weights", str(f), tmp_path=tmp_path), "diag")


def test_binary_weights_file(tmp_path, capsys):
    f = tmp_path / "w.yaml"
    f.write_bytes(bytes(range(256)) * 4)
    one_line_error(*run_sim(capsys, "--weights", str(f), tmp_path=tmp_path), "w.yaml")


def test_binary_csv(tmp_path, capsys):
    f = tmp_path / "p.csv"
    f.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    rc = cli.main(["sim", "--scenario", str(f), "--out", str(tmp_path / "o")])
    one_line_error(rc, capsys.readouterr().err.strip().splitlines(), "p.csv")


def test_csv_with_huge_coordinates(tmp_path, capsys):
    f = tmp_path / "p.csv"
    f.write_text("t,X,Y\n0,0,0\n1,1e300,0\n2,2e300,1\n")
    rc = cli.main(["sim", "--scenario", str(f), "--out", str(tmp_path / "o")])
    one_line_error(rc, capsys.readouterr().err.strip().splitlines(), "coordinate")


@pytest.mark.parametrize("duration", ["0", "-1", "nan", "inf", "1e9"])
def test_bad_duration(duration, tmp_path, capsys):
    rc = cli.main(["sim", "--scenario", "ramp", "--duration", duration, "--out", str(tmp_path / "o")])
    one_line_error(rc, capsys.readouterr().err.strip().splitlines(), "--duration")
    assert not (tmp_path / "o").exists()  # refused before any output


def test_out_pointing_at_a_file(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep me")
    rc = cli.main(["sim", "--scenario", "ramp", "--duration", "1", "--out", str(f)])
    one_line_error(rc, capsys.readouterr().err.strip().splitlines(), "--out", "is a file")
    assert f.read_text() == "keep me"


def test_a_good_run_still_works(tmp_path, capsys):
    rc = cli.main(["sim", "--scenario", "ramp", "--duration", "1", "--out", str(tmp_path / "o")])
    assert rc == 0 and (tmp_path / "o" / "metrics.json").exists()
