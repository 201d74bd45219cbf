"""The prediction's discretisation (MPCSettings.discretisation: euler | rk4 | zoh) against
independent references: scipy's matrix exponential, a classical RK4 step, a fine integration."""
import dataclasses

import numpy as np
import pytest
import scipy.linalg

from av_foundation.params import (DISCRETISATIONS, MPCSettings, ParameterError, default_controller_config,
                               thesis_preset)
from av_foundation import model
from lpv_mpc_controller import kernels
from lpv_mpc_controller.mpc import MPC
from av_foundation.linearisation import heading_columns, jacobians, lpv_matrices

P = thesis_preset("u_shape").vehicle
TS = 0.05
needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba not installed")
_off_pattern = model.vectorised(kernels._off_pattern)  # the kernels' sparsity test, on plain arrays


def frozen_models(seed=0, n=8):
    """(A, B, c) continuous: the LPV form (with heading columns) and the Jacobian affine model
    at random points from vx_min (stiffest: ||A Ts|| > 1) to 30 m/s, and random dense ones."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        vx = 1.0 if k == 0 else rng.uniform(1.0, 30.0)
        x = np.array([vx, rng.uniform(-1, 1), rng.uniform(-7, 7), rng.uniform(-0.5, 0.5),
                      rng.uniform(-300, 300), rng.uniform(-300, 300)])
        u = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-4, 1)])
        A, B = lpv_matrices(x[:1], x[1:2], x[2:3], u[:1], P)
        h4, h5 = heading_columns(x[:1], x[1:2], x[2:3])
        A[0, 4, 2], A[0, 5, 2] = h4[0], h5[0]
        out.append((A[0], B[0], np.array([0, 0, 0, 0, -h4[0] * x[2], -h5[0] * x[2]])))
        Jx, Ju = jacobians(x[None], u[None], P)
        f = np.array(model.rhs.py_func(*x[:4], *u, model.params_tuple(P)))
        out.append((Jx[0], Ju[0], f - Jx[0] @ x - Ju[0] @ u))
    for _ in range(3):
        out.append((rng.normal(size=(6, 6)) * 20, rng.normal(size=(6, 2)) * 10, rng.normal(size=6) * 100))
    return out


def augmented(A, B, c):
    M = np.zeros((9, 9))
    M[:6, :6], M[:6, 6:8], M[:6, 8] = A, B, c
    return M


def both(A, B, c, ts, method):
    """[Ad, Bd, cd] (6 x 9) from the compiled (or, without numba, plain) discretise and the numpy twin."""
    Ad, Bd, cd = np.empty((6, 6)), np.empty((6, 2)), np.empty(6)
    model.discretise(A, B, c, ts, DISCRETISATIONS.index(method), Ad, Bd, cd)
    An, Bn, cn = model.discretise_arrays(A[None], B[None], c[None], ts, method)
    return np.hstack([Ad, Bd, cd[:, None]]), np.hstack([An[0], Bn[0], cn[0][:, None]])


def test_model_and_params_list_the_same_discretisations():
    assert model.DISCRETISATIONS == DISCRETISATIONS == ("euler", "rk4", "zoh")


@pytest.mark.parametrize("k", range(19))
def test_zoh_equals_scipy_expm_of_the_augmented_matrix(k):
    A, B, c = frozen_models()[k]
    E = scipy.linalg.expm(augmented(A, B, c) * TS)[:6]
    tol = 1e-12 * max(1.0, float(np.abs(E).max()))
    for got in both(A, B, c, TS, "zoh"):
        assert np.abs(got - E).max() <= tol, float(np.abs(got - E).max())


@pytest.mark.parametrize("k", range(19))
def test_rk4_equals_one_classical_rk4_step_of_the_frozen_system(k):
    A, B, c = frozen_models()[k]
    rng = np.random.default_rng(k)
    for _ in range(3):
        x, u = rng.normal(size=6) * 5, rng.normal(size=2)

        def f(z):
            return A @ z + B @ u + c
        k1 = f(x)
        k2 = f(x + TS / 2 * k1)
        k3 = f(x + TS / 2 * k2)
        k4 = f(x + TS * k3)
        want = x + TS / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        tol = 1e-12 * max(1.0, float(np.abs(want).max()))
        for got in both(A, B, c, TS, "rk4"):
            pred = got[:, :6] @ x + got[:, 6:8] @ u + got[:, 8]
            assert np.abs(pred - want).max() <= tol


@pytest.mark.parametrize("k", range(19))
def test_euler_is_identity_plus_ts_times_the_model(k):
    A, B, c = frozen_models()[k]
    for got in both(A, B, c, TS, "euler"):
        assert np.array_equal(got, np.hstack([np.eye(6) + TS * A, TS * B, TS * c[:, None]]))


def test_the_three_discretisations_differ_as_their_orders_say():
    """Against expm at a moderate speed: rk4's error is the 5th-order remainder, Euler's the 2nd."""
    A, B, c = frozen_models()[2]
    E = scipy.linalg.expm(augmented(A, B, c) * TS)[:6]
    err = {m: float(np.abs(both(A, B, c, TS, m)[0] - E).max()) for m in DISCRETISATIONS}
    assert err["zoh"] < 1e-6 * err["rk4"] and err["rk4"] < 1e-3 * err["euler"], err


def fine(A, B, c, x, u, ts, n=400):
    """x(ts) of x' = A x + B u + c by n classical RK4 substeps (error ~ (ts / n)^4)."""
    h = ts / n
    for _ in range(n):
        k1 = A @ x + B @ u + c
        k2 = A @ (x + h / 2 * k1) + B @ u + c
        k3 = A @ (x + h / 2 * k2) + B @ u + c
        k4 = A @ (x + h * k3) + B @ u + c
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def prepared(formulation, disc, compiled):
    """An MPC of the u-shape's default setting after one closed-loop step, with its previous plan
    (the scheduling) kept."""
    cfg = default_controller_config().replace(formulation=formulation)
    cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, discretisation=disc, horizon=12, control_horizon=6))
    m = MPC(cfg, compiled=compiled)
    x0 = np.array([12.0, 0.3, 0.4, 0.15, 20.0, 5.0])
    ref = np.array([[12.0, 0, 0.4 + 0.1 * i, 0.2, 20.0 + 0.6 * i, 5.0 + 0.25 * i] for i in range(1, 13)])
    m.step(x0, np.array([0.05, 0.3]), ref)
    return m, x0 + [0.1, 0.05, 0.02, 0.01, 0.2, -0.1], np.array([0.06, 0.2]), ref


@pytest.mark.parametrize("compiled", [pytest.param(True, marks=needs_numba), False])
@pytest.mark.parametrize("formulation", ["lpv", "lpv-thesis"])
def test_zoh_prediction_of_the_frozen_lpv_model_equals_a_fine_integration(formulation, compiled):
    """The free response x_{i+1} = Ad_i x_i + Bd_i u_prev + c_i with zoh is the exact solution of
    each step's frozen LPV model (scheduled on the previous plan) over Ts; Euler's is not."""
    errs = {}
    for disc in ("zoh", "euler"):
        m, x, u, ref = prepared(formulation, disc, compiled)
        m._lpv_model(x, u, heading=formulation == "lpv")
        if compiled:
            kernels.assemble(m.ws.f, m.ws.i, x, u, ref, m.prev_du)
        else:
            m._assemble_numpy(x, u, ref, m.prev_du)
        sx, su = m.sched_x, m.sched_u
        A, B = lpv_matrices(sx[:, 0], sx[:, 1], sx[:, 2], su[:, 0], m.p)
        c = np.zeros((m.N, 6))
        if formulation == "lpv":
            h4, h5 = heading_columns(sx[:, 0], sx[:, 1], sx[:, 2])
            A[:, 4, 2], A[:, 5, 2] = h4, h5
            c[:, 4], c[:, 5] = -h4 * sx[:, 2], -h5 * sx[:, 2]
        xi = x.copy()
        worst = 0.0
        for i in range(m.N):
            xi = fine(A[i], B[i], c[i], xi, u, m.ts)
            worst = max(worst, float(np.abs(m.xf[i + 1] - xi).max()))
        errs[disc] = worst
    assert errs["zoh"] < 1e-9, errs
    assert errs["euler"] > 1e-4, errs  # the check can fail: Euler's prediction is off by much more


@pytest.mark.parametrize("compiled", [pytest.param(True, marks=needs_numba), False])
def test_nmpc_rk4_rollout_is_classical_rk4_of_the_nonlinear_model(compiled):
    m, x, u, ref = prepared("nmpc", "rk4", compiled)
    rng = np.random.default_rng(3)
    u_plan = np.column_stack([rng.uniform(-0.2, 0.2, m.N), rng.uniform(-2, 1, m.N)])
    xs = m._rollout(x, u_plan)
    P_ = model.params_tuple(m.p)
    rhs = model.vectorised(model.rhs)

    def f(z, ui):
        return np.array(rhs(*z[:4], *ui, P_))
    xi = x.copy()
    for i in range(m.N):
        k1 = f(xi, u_plan[i])
        k2 = f(xi + m.ts / 2 * k1, u_plan[i])
        k3 = f(xi + m.ts / 2 * k2, u_plan[i])
        k4 = f(xi + m.ts * k3, u_plan[i])
        xi = xi + m.ts / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        assert np.allclose(xs[i + 1], xi, rtol=0, atol=1e-9 * max(1.0, float(np.abs(xi).max())))


def test_thesis_preset_keeps_euler_whatever_the_default():
    from lpv_mpc_av import sim_cli
    import argparse
    assert thesis_preset("u_shape").mpc.discretisation == "euler"
    p = argparse.ArgumentParser()
    sim_cli.configure_parser(p)
    args = p.parse_args(["--scenario", "u_shape", "--preset", "thesis", "--out", "x"])
    assert sim_cli.build_config(args, "lpv")[0].mpc.discretisation == "euler"
    args = p.parse_args(["--scenario", "u_shape", "--preset", "thesis", "--discretisation", "zoh", "--out", "x"])
    assert sim_cli.build_config(args, "lpv")[0].mpc.discretisation == "zoh"
    args = p.parse_args(["--scenario", "u_shape", "--preset", "default", "--out", "x"])
    assert sim_cli.build_config(args, "lpv")[0].mpc.discretisation == default_controller_config().mpc.discretisation


@pytest.mark.parametrize("formulation", ["lpv", "lpv-thesis", "ltv"])
def test_euler_model_is_the_thesis_arithmetic(formulation):
    """euler: Ad = I + Ts A, Bd = Ts B (to rounding) with exactly the old structure: no entry
    outside the bicycle pattern, so the kernels keep their sparse branch."""
    m, x, u, ref = prepared(formulation, "euler", False)
    m.step(x, u, ref)
    assert not any(_off_pattern(m.A[i]) for i in range(m.N))


@pytest.mark.parametrize("disc", ["rk4", "zoh"])
def test_denser_models_take_the_full_product(disc):
    """rk4 / zoh couple psi to Vy (Ad[2, 1]) and X, Y to the yaw rate (Ad[4, 3]): outside the
    Euler pattern, which _off_pattern detects (so the kernels multiply in full)."""
    m, x, u, ref = prepared("lpv", disc, False)
    m.step(x, u, ref)
    assert all(_off_pattern(m.A[i]) for i in range(m.N))
    assert np.all(m.A[:, 2, 1] != 0.0) and np.all(m.A[:, 4, 3] != 0.0)


def test_discretisation_is_validated():
    for bad in ("Euler", "rk45", "", 4, None, ["zoh"]):
        with pytest.raises(ParameterError, match="discretisation"):
            MPCSettings(discretisation=bad)
    for ok in DISCRETISATIONS:
        assert MPCSettings(discretisation=ok).discretisation == ok


def test_discretisation_is_a_shipped_read_only_parameter_with_choices():
    from av_foundation.ros import params as RP
    from av_foundation.params import config_path, load_ros_params
    spec = {s.name: s for s in RP.controller_specs()}["discretisation"]
    assert spec.read_only and spec.kind == "string"
    assert spec.choices == model.DISCRETISATIONS  # what model.discretise implements, by its own list
    shipped = load_ros_params(config_path("controller.yaml"), "controller")
    assert shipped["discretisation"] in spec.choices
    assert shipped["discretisation"] == spec.default == MPCSettings().discretisation
