"""The plant node with a CommonRoad model: a short lock-step run through the three node processes
equals the ROS-free closed loop on the same plant (1e-9), and a bad plant option is refused."""
import os
import subprocess
import sys

import numpy as np
import pytest

import domains

pytest.importorskip("rclpy")

from av_plant_sim.node import read_trajectory  # noqa: E402
from av_foundation import params as P  # noqa: E402
from lpv_mpc_av.ros_run import run_closed_loop  # noqa: E402
from lpv_mpc_av.sim import simulate  # noqa: E402
from av_foundation.references import make_reference  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]


def domain(offset: int) -> int:
    """A test-local ROS domain from the suite's block (test/domains.py: offsets 30-39, shared by
    the files that run one after another)."""
    return domains.domain(30 + offset % 10)


def test_plant_node_with_commonroad_st_equals_simulate(tmp_path):
    cfg = P.thesis_preset("u_shape", "lpv")
    r = run_closed_loop("u_shape", cfg, "lockstep", 5.0, tmp_path, domain_id=domain(0), plant_model="cr-st",
                        plant_params="2")
    assert r["ok"], r["error"]
    assert all(code == 0 for code in r["exit_codes"].values()), r["exit_codes"]
    given = P.load_ros_params(r["params_files"]["plant"], "plant")
    assert (given["plant_model"], given["plant_params"]) == ("cr-st", "2")
    t_ns, states, inputs, aborted = read_trajectory(r["trajectory_csv"])
    sim = simulate(make_reference("u_shape"), cfg, duration=5.0, plant=P.plant_config("cr-st", "2"))
    assert not aborted and not sim.aborted
    assert states.shape == sim.states.shape == (101, 6)
    assert float(np.max(np.abs(states - sim.states))) <= 1e-9
    assert float(np.max(np.abs(inputs - sim.inputs))) <= 1e-9
    # and it is not the linear plant's trajectory
    lin = simulate(make_reference("u_shape"), cfg, duration=5.0)
    assert not np.allclose(lin.states, states)
    assert "cr-st 2 (BMW 320i)" in open(r["logs"]["plant"]).read()


def test_plant_node_refuses_a_bad_plant_option():
    lib = os.path.join(sys.prefix, "lib", "lpv_mpc_av", "plant")
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain(1)))
    out = subprocess.run([lib, "--ros-args", "-p", "plant_model:=cr-st", "-p", "plant_params:=7"],
                         env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "plant parameters '7'" in out.stdout + out.stderr


def test_lpv_mpc_run_takes_the_plant_options(tmp_path):
    import json
    from lpv_mpc_av import procs
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "lpv_mpc_av.cli", "run", "--scenario", "lane_change", "--duration", "1",
                        "--plant", "pacejka", "--plant-params", "snow", "--out", str(out), "--domain-id",
                        str(domain(2))], capture_output=True, text=True, timeout=180, env=procs.ros_env(domain(2)))
    assert r.returncode == 0, r.stdout + r.stderr
    given = P.load_ros_params(out / "params" / "plant.yaml", "plant")
    assert (given["plant_model"], given["plant_params"]) == ("pacejka", "snow")
    assert json.loads((out / "summary.json").read_text())["ok"]
    assert "pacejka (friction 0.3, C 2, E 1)" in (out / "logs" / "plant.log").read_text()
