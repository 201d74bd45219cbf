"""Every script in examples/ runs (LPV_MPC_EXAMPLES_SHORT=1: a few simulated seconds) and writes its
figures; each stays short; docs/examples.md walks through each; simulate takes a plant object."""
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
OUTPUTS = {"track_thesis_scenario": ["path.png", "cross_track.png", "inputs.png", "errors.png"],
           "track_csv_path": ["path.png", "cross_track.png", "speed_profile.png"],
           "tune_two_weights": ["history.csv", "convergence.png", "state.json"],
           "own_plant": ["path.png"]}


def test_every_example_is_listed_here_and_short():
    assert sorted(p.stem for p in EXAMPLES) == sorted(OUTPUTS)
    for p in EXAMPLES:
        assert len(p.read_text().splitlines()) < 40, p.name


@pytest.mark.parametrize("name", sorted(OUTPUTS))
def test_example_runs_and_writes_its_figures(name, tmp_path):
    env = dict(os.environ, LPV_MPC_EXAMPLES_SHORT="1", MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / f"{name}.py"), str(out)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for f in OUTPUTS[name]:
        assert (out / f).stat().st_size > 0, f
    assert "wrote" in proc.stdout


def test_docs_walk_through_every_example():
    text = (ROOT / "docs" / "examples.md").read_text()
    for p in EXAMPLES:
        assert f"examples/{p.name}" in text, p.name
    assert "docs/examples.md" in (ROOT / "README.md").read_text()


def test_simulate_takes_a_plant_object_and_gives_the_same_run():
    from av_foundation.params import thesis_preset
    from av_foundation.references import make_reference
    from av_plant_sim.vehicle import Plant
    from lpv_mpc_av.sim import simulate
    ref, cfg = make_reference("parabola"), thesis_preset("parabola", "lpv")
    by_config = simulate(ref, cfg, duration=3.0)
    obj = Plant(cfg.vehicle, np.zeros(6) + [5, 0, 0, 0, 0, 0])  # any state: simulate resets it to x0
    by_object = simulate(ref, cfg, duration=3.0, plant=obj)
    assert np.array_equal(by_config.states, by_object.states) and np.array_equal(by_config.inputs, by_object.inputs)
    assert by_object.metrics["plant"] == "linear" and np.array_equal(obj.state, by_object.states[-1])
