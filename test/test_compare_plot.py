"""lpv-mpc compare --plot --out DIR: the table as markdown and one set of figures of all
controllers; the speed-profile figure for untimed paths (also in lpv-mpc sim --plot)."""
import json

import numpy as np
import pytest

from lpv_mpc_av import cli, plots


@pytest.fixture
def curve_csv(tmp_path):
    s = np.linspace(0.0, 120.0, 121)
    path = tmp_path / "curve.csv"
    path.write_text("X,Y\n" + "".join(f"{x:.3f},{15.0 * np.sin(x / 40.0):.3f}\n" for x in s))
    return path


@pytest.fixture
def saved(monkeypatch):
    seen = {}
    save = plots._save

    def capture(fig, path):
        ax = fig.axes[0]
        seen[path.name] = (ax.get_xlabel(), ax.get_ylabel(), [ln.get_label() for ln in ax.get_lines()])
        return save(fig, path)
    monkeypatch.setattr(plots, "_save", capture)
    return seen


def test_compare_plot_writes_table_and_figures_of_all_controllers(tmp_path, curve_csv, saved):
    out = tmp_path / "cmp"
    rc = cli.main(["compare", "--scenario", str(curve_csv), "--speed", "8", "--controllers", "lpv,lti",
                   "--duration", "6", "--plot", "--out", str(out)])
    assert rc == 0
    md = (out / "compare.md").read_text()
    assert "| lpv |" in md and "| lti |" in md
    for fig in ("path", "cross_track", "inputs", "speed_profile"):
        assert (out / f"{fig}.png").read_bytes()[:4] == b"\x89PNG" and f"({fig}.png)" in md
    xlabel, ylabel, lines = saved["speed_profile.png"]
    assert "arc length" in xlabel and lines[0] == "reference speed" and lines[1:] == ["lpv: Vx", "lti: Vx"]
    assert [m["controller"] for m in json.loads((out / "metrics.json").read_text())] == ["lpv", "lti"]


def test_timed_scenarios_have_no_speed_profile_and_out_alone_writes_no_figures(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert cli.main(["compare", "--scenario", "parabola", "--controllers", "lpv", "--duration", "2",
                     "--out", str(out)]) == 0
    assert (out / "compare.md").exists() and not list(out.glob("*.png"))
    assert cli.main(["compare", "--scenario", "parabola", "--controllers", "lpv", "--duration", "2",
                     "--out", str(out), "--plot"]) == 0
    assert {p.name for p in out.glob("*.png")} == {"path.png", "cross_track.png", "inputs.png"}


def test_sim_plot_draws_the_speed_profile_of_an_untimed_path(tmp_path, curve_csv):
    assert cli.main(["sim", "--scenario", str(curve_csv), "--duration", "4", "--plot", "--out", str(tmp_path / "s")]) == 0
    assert (tmp_path / "s" / "speed_profile.png").read_bytes()[:4] == b"\x89PNG"
    assert cli.main(["sim", "--scenario", "ramp", "--duration", "2", "--plot", "--out", str(tmp_path / "r")]) == 0
    assert not (tmp_path / "r" / "speed_profile.png").exists()
