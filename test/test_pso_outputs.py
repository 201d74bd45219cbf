"""PSO outputs a first-time user reads: the verdict against the thesis's weights, integer generation
ticks on the convergence plot, and output files with an ordinary file's mode (umask respected)."""
import os
import re
import stat

import numpy as np
import pytest

from lpv_mpc_av import cli
from lpv_mpc_av.pso_run import HISTORY_FILE, PLOT_FILE, STATE_FILE, convergence_figure, run_pso
from lpv_mpc_av.tune import verdict


def test_verdict_says_worse_only_when_worse():
    assert verdict(2.309, 2.215, "thesis's").startswith("WORSE")
    assert "2.309" in verdict(2.309, 2.215, "thesis's") and "2.215" in verdict(2.309, 2.215, "thesis's")
    assert verdict(2.1, 2.215, "thesis's").startswith("better")


def test_small_tune_compares_with_the_thesis_weights(tmp_path, capsys):
    rc = cli.main(["tune", "--scenario", "parabola", "--swarm", "2", "--generations", "1", "--duration", "2",
                   "--workers", "1", "--no-progress", "--out", str(tmp_path / "t")])
    assert rc == 0
    out = capsys.readouterr().out
    best = float(re.search(r"best fitness (\S+)", out).group(1))
    thesis = float(re.search(r"thesis weights on the same fitness: (\S+)", out).group(1))
    lines = [ln for ln in out.splitlines() if ln.startswith(("WORSE", "better"))]
    assert len(lines) == 1
    assert lines[0].startswith("WORSE") == (best > thesis)
    assert (tmp_path / "t" / "weights.yaml").stat().st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_outputs_are_ordinary_files_under_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        run_pso(lambda x: float(np.sum(x ** 2)), [-1, -1], [1, 1], swarm_size=3, max_iterations=2, seed=1,
                out_dir=tmp_path, progress=False)
    finally:
        os.umask(old)
    for name in (STATE_FILE, HISTORY_FILE, PLOT_FILE):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o666 & ~mask, name


def test_convergence_plot_has_integer_generation_ticks():
    history = [{"generation": g, "best_f": 3.0 / (g + 1), "mean_f": 5.0 / (g + 1)} for g in range(4)]
    fig = convergence_figure(history)
    fig.canvas.draw()
    ticks = fig.axes[0].get_xticks()
    assert len(ticks) >= 2 and np.all(ticks == np.round(ticks))
