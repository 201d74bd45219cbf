"""The main job (``make demo`` = ``lpv-mpc demo``): both runs through the nodes, bags and report;
re-runnable into its own directory, and it refuses a directory it did not write. The linear MPC
diverges on the U-shape after the turn (at 84 s): the plant ends that run with exit 3, and the
demo reports it as the failed run it is and still succeeds."""
import json

import pytest

import domains
from lpv_mpc_av import cli

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_demo_runs_twice_into_its_directory_and_refuses_a_foreign_one(tmp_path, capsys):
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--duration", "6", "--domain-id", str(domains.domain(25))]
    assert cli.main(args) == 0
    report = out / "report" / "report.md"
    first = report.read_text()
    assert "LPV-MPC" in first and "Linear MPC" in first and (out / "report" / "path.png").stat().st_size > 0
    for controller in ("lpv", "lti"):
        assert any((out / controller / "bag").glob("*.mcap"))
        assert json.loads((out / controller / "summary.json").read_text())["outcome"] == "completed"
    (out / "lpv" / "stale.txt").write_text("from an earlier run")
    capsys.readouterr()
    # a second run replaces the first instead of failing on the old bags; 90 s: past the linear
    # MPC's divergence, which the demo reports and survives
    assert cli.main(["demo", "--out", str(out), "--duration", "90", "--domain-id", str(domains.domain(25))]) == 0
    printed = capsys.readouterr().out
    assert not (out / "lpv" / "stale.txt").exists() and report.read_text().count("LPV-MPC") >= 1
    lpv = json.loads((out / "lpv" / "summary.json").read_text())
    lti = json.loads((out / "lti" / "summary.json").read_text())
    assert lpv["ok"] is True and lpv["outcome"] == "completed" and lpv["achieved_duration_s"] == 90.0
    assert lti["ok"] is False and lti["outcome"] == "failed" and lti["exit_codes"]["plant"] == 3
    assert "diverged" in lti["failure"] and lti["achieved_duration_s"] < 90.0
    assert "Linear MPC: failed (diverged" in printed and "LPV-MPC: completed" in printed
    assert "diverged" in report.read_text()  # the report's outcome column says so too
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    capsys.readouterr()
    assert cli.main(["demo", "--out", str(foreign), "--duration", "6", "--domain-id", str(domains.domain(25))]) == 1
    assert "was not written by lpv-mpc demo" in capsys.readouterr().err
    assert (foreign / "notes.txt").read_text() == "keep me" and sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
