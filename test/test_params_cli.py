"""Parameter validation, the ROS 2 layout of the shipped YAML and the lpv-mpc CLI (the shipped values
against the defaults in code: test_defaults.py)."""
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from lpv_mpc_av import cli
from av_foundation.params import (Constraints, MPCSettings, ParameterError, VehicleParams, Weights,
                               config_path, load_ros_params, load_weights)


def test_bad_parameters_are_refused_with_their_name():
    with pytest.raises(ParameterError, match=r"q_diag\[Vy\]"):
        Weights(q=(1, -1, 0, 0, 1, 1), r=(1, 1))
    with pytest.raises(ParameterError, match="6 values"):
        Weights(q=(1, 2), r=(1, 1))
    with pytest.raises(ParameterError, match="mass"):
        VehicleParams(mass=float("nan"))
    with pytest.raises(ParameterError, match="vx_min"):
        Constraints(vx_min=40.0)
    with pytest.raises(ParameterError, match="integer"):
        MPCSettings(horizon=10.5)
    with pytest.raises(ParameterError, match="nanoseconds"):
        MPCSettings(ts=0.0500000001)


def test_weights_files_round_trip(tmp_path):
    f = tmp_path / "w.yaml"
    f.write_text(yaml.safe_dump({"controller": {"ros__parameters": {"q_diag": [1, 2, 3, 4, 5, 6], "r_diag": [7, 8]}}}))
    w = load_weights(str(f))
    assert w.vector().tolist() == [1, 2, 3, 4, 5, 6, 7, 8]
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller: {ros__parameters: {q_diag: [1, 2]}}")
    with pytest.raises(ParameterError, match="r_diag"):
        load_weights(str(bad))
    with pytest.raises(ParameterError, match="not 'thesis'"):
        load_weights("no_such_file.yaml")
    with pytest.raises(ParameterError, match="ros__parameters"):
        broken = tmp_path / "broken.yaml"
        broken.write_text("controller: [1, 2]")
        load_ros_params(broken, "controller")


def test_config_files_use_ros2_parameter_layout():
    for name in ("controller.yaml", "plant.yaml"):
        data = yaml.safe_load(config_path(name).read_text())
        (node, section), = data.items()
        assert "ros__parameters" in section, name


def test_sim_command_writes_timeseries_metrics_and_plots(tmp_path):
    out = tmp_path / "run"
    rc = cli.main(["sim", "--scenario", "parabola", "--controller", "lpv", "--duration", "5", "--out", str(out), "--plot"])
    assert rc == 0
    lines = (out / "timeseries.csv").read_text().splitlines()
    header = lines[0].split(",")
    for col in ("t", "Vx", "Vy", "psi", "psidot", "X", "Y", "delta", "a", "step_ms"):
        assert col in header
    assert len(lines) == 1 + 101
    m = json.loads((out / "metrics.json").read_text())
    for key in ("cross_track_rms_m", "cross_track_max_m", "position_rms_m", "position_max_m", "heading_rms_deg",
                "max_violation", "qp_failures", "step_ms_median", "step_ms_p99", "fitness"):
        assert key in m
    assert set(m["max_violation"]) >= {"delta", "ddelta", "daccel", "accel", "vx", "vy"}
    assert m["config"]["mpc"]["horizon"] == 10  # thesis preset for a thesis scenario
    for png in ("path.png", "inputs.png", "errors.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the CSV holds the run's exact numbers
    row = lines[50].split(",")
    assert float(row[header.index("t")]) == pytest.approx(49 * 0.05)


def test_sim_command_on_a_csv_path_and_errors(tmp_path, capsys):
    path = tmp_path / "path.csv"
    xs = np.linspace(0, 300, 61)
    path.write_text("X,Y\n" + "\n".join(f"{x},{5 * np.sin(x / 50)}" for x in xs))
    assert cli.main(["sim", "--scenario", str(path), "--speed", "12", "--out", str(tmp_path / "o"), "--duration", "4"]) == 0
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["config"]["mpc"]["horizon"] == MPCSettings().horizon  # the shipped default config
    assert m["cross_track_max_m"] < 0.1
    assert cli.main(["sim", "--scenario", "nowhere", "--out", str(tmp_path / "x")]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    assert cli.main(["sim", "--scenario", "ramp", "--horizon", "5", "--control-horizon", "9", "--out", str(tmp_path / "y")]) == 2


def test_compare_prints_one_markdown_row_per_controller():
    r = subprocess.run([sys.executable, "-m", "lpv_mpc_av.cli", "compare", "--scenario", "ramp", "--duration", "3"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = [l for l in r.stdout.splitlines() if l.startswith("| ")]
    assert [row.split("|")[1].strip() for row in rows[1:]] == ["lpv", "lpv-thesis", "ltv", "lti", "nmpc"]


def test_unknown_command_is_an_error(capsys):
    assert cli.main(["frobnicate"]) == 2
    assert cli.main([]) == 0
