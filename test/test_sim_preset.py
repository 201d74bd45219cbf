"""``--preset auto`` of lpv-mpc sim: the thesis weights only on the plant they were tuned for."""
import argparse

import pytest

from av_foundation.params import default_controller_config, thesis_preset
from lpv_mpc_av import sim_cli


def _args(*argv):
    p = argparse.ArgumentParser()
    sim_cli.configure_parser(p)
    return p.parse_args([*argv, "--out", "x"])


@pytest.mark.parametrize("plant", [None, "linear"])
def test_auto_keeps_the_thesis_preset_on_the_linear_plant(plant, capsys):
    extra = ["--plant", plant] if plant else []
    cfg, preset = sim_cli.build_config(_args("--scenario", "ramp", *extra), "lpv")
    assert preset == "thesis"
    assert cfg.weights == thesis_preset("ramp", "lpv").weights
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("plant", ["cr-st", "pacejka", "cr-mb"])
def test_auto_picks_default_on_another_plant_and_says_so(plant, capsys):
    cfg, preset = sim_cli.build_config(_args("--scenario", "ramp", "--plant", plant, "--plant-params", "1")
                                       if plant.startswith("cr") else _args("--scenario", "ramp", "--plant", plant),
                                       "lpv")
    assert preset == "default"
    assert cfg.weights == default_controller_config().weights
    assert cfg.weights != thesis_preset("ramp", "lpv").weights
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lpv-mpc sim: note: ") and plant in err[0]


def test_an_explicit_thesis_preset_is_kept_on_another_plant(capsys):
    cfg, preset = sim_cli.build_config(_args("--scenario", "ramp", "--plant", "cr-st", "--preset", "thesis"), "lpv")
    assert preset == "thesis" and cfg.weights == thesis_preset("ramp", "lpv").weights
    assert capsys.readouterr().err == ""


def test_auto_on_a_non_thesis_scenario_is_default_without_a_note(capsys):
    _cfg, preset = sim_cli.build_config(_args("--scenario", "lane_change", "--plant", "cr-st"), "lpv")
    assert preset == "default" and capsys.readouterr().err == ""
