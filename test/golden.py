"""Recorded closed-loop timeseries: the behaviour a refactoring must leave unchanged.

``python test/golden.py`` (from the repository root, in the venv) records every case of
:data:`CASES` into ``test/data/golden_sim.npz``; ``test/test_golden.py`` runs the same cases and
compares states and commands to 1e-9. Record again only when a change of behaviour is intended,
and say so in the commit message.
"""
from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

DATA = pathlib.Path(__file__).with_name("data") / "golden_sim.npz"
DURATION_S = 6.0
SCENARIOS = ("ramp", "parabola", "u_shape", "lane_change", "excite")
CONTROLLERS = ("lpv", "lpv-thesis", "ltv", "lti", "nmpc")
# (scenario, controller, plant model, extra MPC settings): every controller on every scenario on
# the controller's own plant, and the LPV-MPC on the other plant families and with the delay,
# servo, disturbance and discretisation options that have code paths of their own.
CASES = [(s, c, "linear", ()) for s in SCENARIOS for c in CONTROLLERS] + [
    ("lane_change", "lpv", "pacejka", ()),
    ("lane_change", "lpv", "cr-st", ()),
    ("u_shape", "lpv", "cr-std", ()),
    ("lane_change", "lpv", "linear", (("actuation_delay", 0.05), ("servo_tau", 0.05))),
    ("lane_change", "lpv", "linear", (("disturbance_gain", 0.5),)),
    ("u_shape", "lpv", "linear", (("discretisation", "rk4"),)),
]


def case_key(case) -> str:
    scenario, controller, plant, extra = case
    tail = ",".join(f"{k}={v}" for k, v in extra)
    return f"{scenario}|{controller}|{plant}|{tail}"


def run_case(case):
    """(states, inputs) of one case's closed loop."""
    from av_foundation.params import default_controller_config, plant_config, thesis_preset
    from lpv_mpc_av.sim import simulate
    from av_foundation.references import make_reference

    scenario, controller, plant, extra = case
    thesis = scenario in ("ramp", "parabola", "u_shape")
    cfg = thesis_preset(scenario, controller) if thesis else \
        default_controller_config().replace(formulation=controller)
    if extra:
        cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, **dict(extra)))
    res = simulate(make_reference(scenario), cfg, duration=DURATION_S, plant=plant_config(plant),
                   compute_metrics=False)
    return res.states, res.inputs


def record(path: pathlib.Path = DATA) -> None:
    arrays = {}
    for case in CASES:
        states, inputs = run_case(case)
        arrays[case_key(case) + "|states"] = states
        arrays[case_key(case) + "|inputs"] = inputs
        print(case_key(case), states.shape[0] - 1, "steps")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


if __name__ == "__main__":
    record()
