"""The main job (``make demo`` = ``lpv-mpc demo``): both runs through the nodes, bags and report;
re-runnable into its own directory, and it refuses a directory it did not write."""
import json

import domains
from lpv_mpc_av import cli


def test_demo_runs_twice_into_its_directory_and_refuses_a_foreign_one(tmp_path, capsys):
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--duration", "6", "--domain-id", str(domains.domain(25))]
    assert cli.main(args) == 0
    report = out / "report" / "report.md"
    first = report.read_text()
    assert "LPV-MPC" in first and "Linear MPC" in first and (out / "report" / "path.png").stat().st_size > 0
    for controller in ("lpv", "lti"):
        assert any((out / controller / "bag").glob("*.mcap"))
    (out / "lpv" / "stale.txt").write_text("from an earlier run")
    assert cli.main(args) == 0  # a second run replaces the first instead of failing on the old bags
    assert not (out / "lpv" / "stale.txt").exists() and report.read_text().count("LPV-MPC") >= 1
    for controller in ("lpv", "lti"):
        assert json.loads((out / controller / "summary.json").read_text())["ok"] is True
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    capsys.readouterr()
    assert cli.main(["demo", "--out", str(foreign), "--duration", "6", "--domain-id", str(domains.domain(25))]) == 1
    assert "was not written by lpv-mpc demo" in capsys.readouterr().err
    assert (foreign / "notes.txt").read_text() == "keep me" and sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
