"""lpv-mpc tune: closed-loop fitness, penalties, parallel and Dask reproducibility, resume, outputs."""
import argparse
import json

import numpy as np
import pytest
import yaml

from lpv_mpc_av import cli
from av_foundation.params import THESIS_WEIGHTS, load_weights, thesis_preset
from lpv_mpc_av.tune import DIVERGED_PENALTY, INVALID_PENALTY, ClosedLoopFitness, configure_parser, tune


def args_for(tmp_path, *extra):
    p = argparse.ArgumentParser()
    configure_parser(p)
    return p.parse_args(["--scenario", "parabola", "--swarm", "4", "--generations", "2", "--duration", "3",
                         "--out", str(tmp_path), "--no-progress", *extra])


def test_fitness_is_the_thesis_integral_and_penalties_are_finite():
    f = ClosedLoopFitness("parabola", thesis_preset("parabola", "lpv"), duration=5.0)
    good = f.evaluate(THESIS_WEIGHTS["parabola"].vector())
    assert good["fitness"] == pytest.approx(good["metrics"]["fitness"]) and good["fitness"] > 0
    assert f(np.zeros(8)) == INVALID_PENALTY  # all-zero Q is refused by the controller
    # the thesis LPV form with these weights diverges: a finite penalty ranked by how long it lasted
    bad = ClosedLoopFitness("ramp", thesis_preset("ramp", "lpv-thesis"), duration=40.0)
    out = bad.evaluate(THESIS_WEIGHTS["ramp"].vector())
    assert DIVERGED_PENALTY <= out["fitness"] < 2 * DIVERGED_PENALTY and "diverged" in out["reason"]


def test_parallel_tuning_reproduces_serial_bit_for_bit(tmp_path):
    serial, *_ = tune(args_for(tmp_path / "s", "--workers", "1"), progress=False)
    pool, best, check, out, _ = tune(args_for(tmp_path / "p", "--workers", "2"), progress=False)
    assert np.array_equal(serial.x, pool.x) and serial.f == pool.f
    w = load_weights(str(out / "weights.yaml"))
    assert np.array_equal(w.vector(), pool.x)
    assert check["fitness"] == pool.f  # the written weights reproduce the reported fitness
    rows = (out / "history.csv").read_text().splitlines()
    assert len(rows) == 1 + 2
    assert (out / "convergence.png").exists() and json.loads((out / "state.json").read_text())


def test_dask_local_cluster_gives_the_process_pool_result(tmp_path):
    distributed = pytest.importorskip("distributed", reason="dask extra not installed")
    pool, *_ = tune(args_for(tmp_path / "p", "--workers", "2"), progress=False)
    with distributed.LocalCluster(host="127.0.0.1", n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask_res, *_ = tune(args_for(tmp_path / "d", "--dask", cluster.scheduler_address), progress=False)
    assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
    assert np.array_equal(pool.x, dask_res.x) and pool.f == dask_res.f


def test_resume_continues_to_the_same_result(tmp_path):
    full, *_ = tune(args_for(tmp_path / "full", "--workers", "1", "--generations", "3"), progress=False)
    tune(args_for(tmp_path / "part", "--workers", "1", "--generations", "2"), progress=False)
    p = argparse.ArgumentParser()
    configure_parser(p)
    resumed_args = p.parse_args(["--scenario", "parabola", "--swarm", "4", "--generations", "3", "--duration", "3",
                                 "--resume", str(tmp_path / "part"), "--no-progress", "--workers", "1"])
    resumed, *_ = tune(resumed_args, progress=False)
    assert np.array_equal(full.x, resumed.x) and full.f == resumed.f
    # a different problem is refused
    rc = cli.main(["tune", "--scenario", "ramp", "--swarm", "4", "--generations", "3", "--duration", "3",
                   "--resume", str(tmp_path / "part"), "--no-progress", "--workers", "1"])
    assert rc == 2


def test_tuned_weights_load_in_sim(tmp_path):
    tune(args_for(tmp_path / "t", "--workers", "1"), progress=False)
    doc = yaml.safe_load((tmp_path / "t" / "weights.yaml").read_text())
    assert set(doc["controller"]["ros__parameters"]) == {"q_diag", "r_diag"}
    assert cli.main(["sim", "--scenario", "parabola", "--duration", "2", "--weights",
                     str(tmp_path / "t" / "weights.yaml"), "--out", str(tmp_path / "sim")]) == 0
    m = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert m["config"]["weights"]["q_diag"] == doc["controller"]["ros__parameters"]["q_diag"]
