"""Offline analysis of lock-step bags and the replay regression check (issue: bags).

One lock-step run through the nodes is recorded; its bag must give the same metrics as the
ROS-free run (1e-6), the report must hold the thesis figures, replay-check must reproduce every
recorded command exactly (through a fresh controller node, and offline), and damaged bags must
give one-line errors.
"""
import json
import shutil

import pytest

import domains

from lpv_mpc_av import cli
from av_foundation.params import thesis_preset
from lpv_mpc_av.sim import simulate
from av_foundation.references import make_reference

pytestmark = pytest.mark.ros

SCENARIO, DURATION = "parabola", 12.0
NUMERIC = ("cross_track_rms_m", "cross_track_max_m", "position_rms_m", "position_max_m", "heading_rms_deg",
           "heading_max_deg", "speed_rms_mps", "fitness", "qp_failures", "duration_s", "steps")



@pytest.fixture(scope="module")
def lockstep_bags(tmp_path_factory):
    from lpv_mpc_av.ros_run import run_closed_loop
    root = tmp_path_factory.mktemp("runs")
    bags = {}
    for k, controller in enumerate(("lpv", "lti")):
        out = root / controller
        r = run_closed_loop(SCENARIO, thesis_preset(SCENARIO, controller), mode="lockstep", duration=DURATION,
                            out_dir=out, bag_dir=out / "bag", domain_id=domains.domain(22 + k), weights=None, timeout_s=240)
        assert r["ok"], r.get("error")
        bags[controller] = out / "bag"
    return bags


@pytest.mark.jazzy
def test_bag_metrics_equal_the_offline_run(lockstep_bags):
    from lpv_mpc_av import report
    runs, _ = report.analyse([lockstep_bags["lpv"]], scenario=SCENARIO)
    from_bag = runs[0]["metrics"]
    offline = simulate(make_reference(SCENARIO), thesis_preset(SCENARIO, "lpv"), duration=DURATION).metrics
    for key in NUMERIC:
        assert from_bag[key] == pytest.approx(offline[key], abs=1e-6, rel=0), key
    for key, v in offline["max_violation"].items():
        assert from_bag["max_violation"][key] == pytest.approx(v, abs=1e-6), key


@pytest.mark.slow
def test_report_reproduces_the_thesis_comparison_in_one_call(lockstep_bags, tmp_path):
    out = tmp_path / "report"
    rc = cli.main(["report", str(lockstep_bags["lpv"]), str(lockstep_bags["lti"]), "--out", str(out),
                   "--labels", "LPV-MPC,Linear MPC"])
    assert rc == 0
    md = (out / "report.md").read_text()
    assert "| LPV-MPC |" in md and "| Linear MPC |" in md
    for fig in ("path", "inputs", "velocities", "yaw", "position", "errors", "step_time_hist", "constraint_activity"):
        assert (out / f"{fig}.png").read_bytes()[:4] == b"\x89PNG", fig
        assert f"({fig}.png)" in md
    metrics = json.loads((out / "metrics.json").read_text())
    assert [m["label"] for m in metrics] == ["LPV-MPC", "Linear MPC"]
    assert metrics[1]["cross_track_max_m"] > 10 * metrics[0]["cross_track_max_m"]
    # the scenario is taken from the bag when not given
    assert cli.main(["report", str(lockstep_bags["lpv"]), "--out", str(tmp_path / "r2")]) == 0


@pytest.mark.jazzy
def test_replay_check_reproduces_recorded_commands(lockstep_bags, capsys):
    bag = str(lockstep_bags["lpv"])
    assert cli.main(["replay-check", bag, "--offline"]) == 0
    assert "OK" in capsys.readouterr().out
    assert cli.main(["replay-check", bag, "--domain-id", str(domains.domain(24))]) == 0  # lock-step: no rate
    out = capsys.readouterr().out
    assert "0 not answered" in out and "OK" in out


@pytest.mark.jazzy
def test_replay_check_detects_a_changed_controller(lockstep_bags, tmp_path, capsys):
    import yaml
    from lpv_mpc_av.bag.replay_check import controller_params
    params = controller_params(lockstep_bags["lpv"])
    params["q_diag"] = [v * 2 for v in params["q_diag"]]
    f = tmp_path / "changed.yaml"
    f.write_text(yaml.safe_dump({"controller": {"ros__parameters": params}}))
    assert cli.main(["replay-check", str(lockstep_bags["lpv"]), "--offline", "--params-file", str(f)]) == 1
    assert "DIFFERENT" in capsys.readouterr().out


@pytest.mark.jazzy
def test_damaged_bags_give_one_line_errors(lockstep_bags, tmp_path, capsys):
    bag = tmp_path / "bag"
    shutil.copytree(lockstep_bags["lpv"], bag)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    assert cli.main(["report", str(bag), "--out", str(tmp_path / "r"), "--scenario", SCENARIO]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lpv-mpc report: error:" in err[0] and "Traceback" not in err[0]
    assert cli.main(["report", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r")]) == 2
    assert "nowhere" in capsys.readouterr().err


@pytest.mark.jazzy
def test_repair_keeps_the_run_parameters(lockstep_bags, tmp_path, capsys):
    """custom_data (scenario, controller parameters) lives in the MCAP too: a repaired bag,
    even one whose metadata.yaml was lost, still replays OK with the run's parameters."""
    from lpv_mpc_av.bag import metadata as md_mod
    from lpv_mpc_av.bag.replay_check import CUSTOM_PARAMS_KEY, CUSTOM_SCENARIO_KEY
    bag = tmp_path / "bag"
    shutil.copytree(lockstep_bags["lpv"], bag)
    before = md_mod.read(bag).custom_data
    assert before[CUSTOM_SCENARIO_KEY] == SCENARIO and CUSTOM_PARAMS_KEY in before
    (bag / "metadata.yaml").unlink()
    assert cli.main(["bag", "repair", str(bag), "--rewrite", "always"]) == 0
    assert md_mod.read(bag).custom_data == before
    capsys.readouterr()
    assert cli.main(["replay-check", str(bag), "--offline"]) == 0
    assert "OK" in capsys.readouterr().out
