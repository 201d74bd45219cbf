"""lpv-mpc report as the thesis's chapter 5, from bags of ROS-free runs (test/sim_bag.py): the
scenario and recorded settings first, the cross-track figure, inputs with their limits, a log-axis
step-time histogram, human constraint labels without noise panels, and a diverged run kept off
non-physical axes."""
import numpy as np
import pytest

from av_foundation.params import thesis_preset
from av_foundation.references import make_reference
from lpv_mpc_av import cli, plots, report
from lpv_mpc_av.sim import simulate

from sim_bag import write_sim_bag

SCENARIO, DURATION = "parabola", 8.0


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for name in ("lpv", "lti"):
        r = simulate(make_reference(SCENARIO), thesis_preset(SCENARIO, name), duration=DURATION)
        write_sim_bag(r, root / name, SCENARIO, plant="cr-st (CommonRoad set 2)" if name == "lti" else "linear")
        out[name] = (root / name, r)
    return out


@pytest.fixture
def figures(monkeypatch):
    """Every figure the plots module saves: file name -> the Figure's axes (limits, scales, labels)."""
    seen = {}
    save = plots._save

    def capture(fig, path):
        seen[path.name] = [(ax.get_xlim(), ax.get_ylim(), ax.get_xscale(), ax.get_yscale(), ax.get_ylabel(),
                            [t.get_text() for t in (ax.get_legend().get_texts() if ax.get_legend() else [])])
                           for ax in fig.axes]
        return save(fig, path)
    monkeypatch.setattr(plots, "_save", capture)
    return seen


def test_report_opens_with_scenario_and_recorded_settings(bags, tmp_path, figures):
    out = tmp_path / "r"
    assert cli.main(["report", str(bags["lpv"][0]), str(bags["lti"][0]), "--out", str(out),
                     "--labels", "LPV-MPC,Linear MPC"]) == 0
    md = (out / "report.md").read_text()
    assert md.index("## Scenario: parabola") < md.index("## Run settings") < md.index("| controller |")
    cfg = thesis_preset(SCENARIO, "lti")
    row = next(ln for ln in md.splitlines() if ln.startswith("| Linear MPC | lti |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:6] == [str(cfg.mpc.horizon), str(cfg.mpc.control_horizon), f"{cfg.mpc.ts:g}", cfg.mpc.discretisation]
    assert f"{cfg.weights.q[4]:g}" in cells[6] and cells[-2:] == ["cr-st (CommonRoad set 2)", "lockstep"]
    assert "(cross_track.png)" in md and (out / "cross_track.png").read_bytes()[:4] == b"\x89PNG"
    # cross-track: log axis, both runs with their maxima
    (_, ylim, _, yscale, _, legend), = figures["cross_track.png"]
    assert yscale == "log" and ylim[0] == pytest.approx(plots.CROSS_TRACK_FLOOR_M)
    assert [t.split(",")[0] for t in legend] == ["LPV-MPC", "Linear MPC"]
    # inputs: the recorded limits drawn and the axes around them
    (_, yd, *_, ld), (_, ya, *_, la) = figures["inputs.png"]
    c = cfg.constraints
    assert yd[0] < -np.degrees(c.delta_max) < np.degrees(c.delta_max) < yd[1] < 1.3 * np.degrees(c.delta_max)
    assert ya[0] < c.accel_min and ya[1] > c.accel_max and any("limits" in t for t in ld + la)
    # step-time histogram: log x, ms in the label and the legend
    (_, _, xscale, _, _, legend), = figures["step_time_hist.png"]
    assert xscale == "log" and all(t.endswith(" ms") and "median" in t for t in legend)


def test_constraint_activity_has_human_labels_and_no_noise_panels(bags):
    runs, _ = report.analyse([bags["lpv"][0], bags["lti"][0]])
    labels = [label for label, _ in report.activity_series(runs)]
    assert not any(lab.startswith("Vy soft bound") for lab in labels)  # max |value| 1e-12: noise
    slack_seen = any(np.max(r.slack[:, 0]) >= report.NOISE for _, r in bags.values())
    assert any(lab.startswith("Vx soft bound active") for lab in labels) == slack_seen
    assert not any("_" in lab for lab in labels)
    assert report.activity_label("active_soft_vx").startswith("Vx soft bound active")


def test_a_diverged_run_stays_off_non_physical_axes(bags, tmp_path, figures):
    _, good = bags["lpv"]
    ref = make_reference(SCENARIO)
    ref_xy = ref.path_xy()
    states = good.states.copy()
    states[:, 5] += np.geomspace(1e-3, 1e5, len(states))  # runs away to 100 km
    runs = [{"t": good.t, "states": good.states, "inputs": good.inputs, "label": "LPV-MPC"},
            {"t": good.t, "states": states, "inputs": good.inputs, "label": "Linear MPC", "aborted": "diverged"}]
    plots.path_figure(runs, ref_xy, tmp_path / "path.png")
    (xlim, ylim, _, _, _, legend), = figures["path.png"]
    box = plots.path_box(ref_xy)
    assert box[2] <= ylim[0] and ylim[1] <= box[3] + 1e-9 and box[0] <= xlim[0]
    assert legend[2] == "Linear MPC (diverged: leaves the plot)" and legend[1] == "LPV-MPC"
    assert plots.off_plot(runs[1], box) and not plots.off_plot(runs[0], box)
    # a good pair of runs keeps the automatic axes and plain labels
    plots.path_figure(runs[:1], ref_xy, tmp_path / "good.png")
    assert figures["good.png"][0][5] == ["reference", "LPV-MPC"]


def test_run_bags_record_the_plant_for_the_report(bags, tmp_path):
    import shutil

    from av_foundation.params import plant_config
    from lpv_mpc_av.bag.replay_check import annotate_bag
    from lpv_mpc_av.ros_run import _plant_label
    bag = tmp_path / "bag"
    shutil.copytree(bags["lpv"][0], bag)
    label = _plant_label({"plant_model": "cr-st", "plant_params": "1"})
    assert label == plant_config("cr-st", "1").label() and label != _plant_label({"plant_model": "linear"})
    annotate_bag(bag, plant=label)
    assert report.recorded_settings(bag)["plant"] == label
    assert report.recorded_settings(bag)["cfg"] == thesis_preset(SCENARIO, "lpv")
