"""Prediction models against the nonlinear right-hand side; the plant integrator's accuracy."""
import math

import numpy as np
import pytest

from av_foundation.model import dynamics, rk4_step
from av_plant_sim.vehicle import Plant, PlantDomainError
from av_foundation.params import VehicleParams, thesis_preset
from lpv_mpc_controller.mpc import MPC
from av_foundation.linearisation import f_batch, heading_columns, jacobians, lpv_matrices

P = VehicleParams()


def random_points(n=200, seed=0):
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(1.0, 30.0, n), rng.uniform(-2.0, 2.0, n), rng.uniform(-7, 7, n),
                         rng.uniform(-0.5, 0.5, n), rng.uniform(-1e3, 1e3, n), rng.uniform(-1e3, 1e3, n)])
    u = np.column_stack([rng.uniform(-math.pi / 6, math.pi / 6, n), rng.uniform(-4.0, 1.0, n)])
    return x, u


def test_lpv_factorisation_reproduces_nonlinear_rhs():
    x, u = random_points()
    A, B = lpv_matrices(x[:, 0], x[:, 1], x[:, 2], u[:, 0], P)
    lpv = np.einsum("nij,nj->ni", A, x) + np.einsum("nij,nj->ni", B, u)
    exact = np.array([dynamics(xi, ui, P) for xi, ui in zip(x, u)])
    scale = np.maximum(1.0, np.abs(exact))
    assert np.max(np.abs(lpv - exact) / scale) < 1e-12


def test_f_batch_equals_scalar_rhs():
    x, u = random_points(seed=1)
    exact = np.array([dynamics(xi, ui, P) for xi, ui in zip(x, u)])
    assert np.max(np.abs(f_batch(x, u, P) - exact)) < 1e-10


def test_jacobian_equals_central_differences():
    x, u = random_points(50, seed=2)
    Jx, Ju = jacobians(x, u, P)
    for k in range(x.shape[0]):
        for j in range(6):
            h = 1e-6 * max(1.0, abs(x[k, j]))
            xp, xm = x[k].copy(), x[k].copy()
            xp[j] += h
            xm[j] -= h
            col = (np.array(dynamics(xp, u[k], P)) - np.array(dynamics(xm, u[k], P))) / (2 * h)
            assert np.allclose(Jx[k, :, j], col, rtol=1e-6, atol=1e-6), (k, j)
        for j in range(2):
            h = 1e-7
            up, um = u[k].copy(), u[k].copy()
            up[j] += h
            um[j] -= h
            col = (np.array(dynamics(x[k], up, P)) - np.array(dynamics(x[k], um, P))) / (2 * h)
            assert np.allclose(Ju[k, :, j], col, rtol=1e-6, atol=1e-6), (k, j)


def test_heading_columns_are_the_position_jacobian():
    x, u = random_points(20, seed=3)
    Jx, _ = jacobians(x, u, P)
    a42, a52 = heading_columns(x[:, 0], x[:, 1], x[:, 2])
    assert np.allclose(Jx[:, 4, 2], a42) and np.allclose(Jx[:, 5, 2], a52)


@pytest.mark.parametrize("formulation", ["lpv", "lpv-thesis"])
def test_mpc_fused_discretisation_matches_lpv_matrices(formulation):
    """The controller's in-place Ad, Bd equal I + Ts A and Ts B of the reference factorisation."""
    cfg = thesis_preset("ramp", formulation)
    mpc = MPC(cfg)
    x, u = random_points(cfg.mpc.horizon, seed=4)
    mpc.prev_x_pred = np.vstack([x[:1], x])
    mpc.prev_u_plan = u
    mpc._lpv_model(x[0], u[0], heading=(formulation == "lpv"))
    sx, su = mpc.sched_x, mpc.sched_u
    A, B = lpv_matrices(sx[:, 0], sx[:, 1], sx[:, 2], su[:, 0], P)
    if formulation == "lpv":
        A[:, 4, 2], A[:, 5, 2] = heading_columns(sx[:, 0], sx[:, 1], sx[:, 2])
    ts = cfg.mpc.ts
    assert np.allclose(mpc.A, np.eye(6) + ts * A, rtol=0, atol=1e-12)
    assert np.allclose(mpc.B, ts * B, rtol=0, atol=1e-12)
    # scheduling: the previous prediction shifted by one step, the first point is the current state
    assert np.array_equal(sx[0], x[0]) and np.array_equal(sx[1:], x[1:])


def test_plant_integration_error_below_micrometre_over_a_scenario():
    """RK4 with the default 4 substeps against a 32x finer RK4 over the U-shape's inputs (140 s)."""
    from lpv_mpc_av.sim import simulate
    from av_foundation.references import make_reference
    ref = make_reference("u_shape")
    run = simulate(ref, thesis_preset("u_shape", "lpv"), compute_metrics=False)
    assert not run.aborted
    x_coarse = tuple(run.states[0])
    x_fine = tuple(run.states[0])
    worst = 0.0
    for u in run.inputs:
        x_coarse = rk4_step(x_coarse, u, 0.05, P, substeps=4)
        x_fine = rk4_step(x_fine, u, 0.05, P, substeps=128)
        worst = max(worst, math.hypot(x_coarse[4] - x_fine[4], x_coarse[5] - x_fine[5]))
    assert worst < 1e-6, worst
    # the closed loop used exactly this integrator
    assert np.allclose(run.states[-1], x_coarse, atol=0, rtol=0)


def test_plant_refuses_to_leave_model_domain():
    with pytest.raises(PlantDomainError, match="singular"):
        Plant(P, [0.1, 0, 0, 0, 0, 0])
    plant = Plant(P, [1.0, 0, 0, 0, 0, 0])
    with pytest.raises(PlantDomainError):
        for _ in range(100):
            plant.step([0.0, -4.0], 0.05)
    with pytest.raises(ValueError, match="not finite"):
        Plant(P, [10.0, 0, 0, 0, 0, 0]).step([float("nan"), 0.0], 0.05)


def test_rk4_step_is_classical_rk4_of_rhs():
    """The written-out integrator equals a textbook RK4 of dynamics() (to rounding)."""
    x, u, h = (15.0, 0.3, 0.7, 0.05, 10.0, -5.0), (0.1, 0.5), 0.0125

    def add(a, b, s):
        return tuple(ai + s * bi for ai, bi in zip(a, b))
    y = x
    for _ in range(4):
        k1 = dynamics(y, u, P)
        k2 = dynamics(add(y, k1, h / 2), u, P)
        k3 = dynamics(add(y, k2, h / 2), u, P)
        k4 = dynamics(add(y, k3, h), u, P)
        y = tuple(yi + h / 6 * (a + 2 * b + 2 * c + d) for yi, a, b, c, d in zip(y, k1, k2, k3, k4))
    assert np.allclose(rk4_step(x, u, 0.05, P, substeps=4), y, rtol=1e-14, atol=1e-12)
