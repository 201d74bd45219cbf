"""osqp_rho_cap: a solve that adapted OSQP's rho above osqp_rho hands the next QP osqp_rho.

Mechanism test (no timing): the U-shape's turn at Np = 30 / Nc = 15 with the thesis weights is
where OSQP's adaptation moves rho up inside hard QPs. With the cap, the rho in use after every step
is at most osqp_rho; without it, some step ends with a larger rho (so the test can fail).
"""
import dataclasses

import numpy as np
import pytest

from av_foundation.params import MPCSettings, ParameterError, thesis_preset
from lpv_mpc_av.sim import simulate
from lpv_mpc_controller import core as core_mod
from av_foundation.references import make_reference


def _rhos_after_steps(cap: int, monkeypatch):
    cfg = thesis_preset("u_shape", "lpv")
    cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, horizon=30, control_horizon=15, osqp_rho_cap=cap))
    seen = []
    orig = core_mod.ControllerCore.compute

    def spy(self, *a, **k):
        cmd = orig(self, *a, **k)
        inner = self.mpc.solver._solver
        seen.append((inner.get_settings().rho, inner.info.rho_updates))
        return cmd
    monkeypatch.setattr(core_mod.ControllerCore, "compute", spy)
    # the first 0.6 s of the turn (it starts at about 39 s)
    simulate(make_reference("u_shape"), cfg, duration=39.6, compute_metrics=False)
    return cfg.mpc.osqp_rho, np.array(seen)


def test_rho_is_capped_after_an_adapting_solve(monkeypatch):
    rho0, seen = _rhos_after_steps(1, monkeypatch)
    assert np.any(seen[:, 1] > 0)  # some solve adapted rho: the mechanism is exercised
    assert np.all(seen[:, 0] <= rho0)


def test_without_the_cap_rho_stays_where_the_adaptation_left_it(monkeypatch):
    rho0, seen = _rhos_after_steps(0, monkeypatch)
    assert np.any(seen[:, 0] > rho0)


def test_rho_settings_are_validated():
    for bad in ({"osqp_rho": 0.0}, {"osqp_rho_cap": 2}, {"osqp_adaptive_rho_interval": 1.5}):
        with pytest.raises(ParameterError):
            MPCSettings(**bad)


def test_rho_of_a_qp_with_an_active_soft_constraint_is_kept():
    """The cap's exception: a solution with an active slack keeps the adapted rho (the hard cases,
    an infeasible timed path or a far-off start, converge faster there); without one, the cap
    applies."""
    from lpv_mpc_controller.mpc import MPC
    from lpv_mpc_controller.qp_solver import SLACK_ACTIVE
    cfg = thesis_preset("u_shape", "lpv")
    mpc = MPC(cfg)
    inner = mpc.solver._solver
    rho0 = cfg.mpc.osqp_rho
    z = np.zeros(mpc.nz)
    for slack, expected in ((10 * SLACK_ACTIVE, 1.0), (0.0, rho0)):
        inner.update_rho(1.0)
        z[mpc.nd + 2] = slack
        mpc._qp.cap_rho(z)
        assert inner.get_settings().rho == pytest.approx(expected)
