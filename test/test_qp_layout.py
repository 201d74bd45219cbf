"""The QP written once: the layout's families against the constraints they stand for, the built
matrices against the layout, the formulations' properties and the solver adapter on its own."""
import numpy as np
import pytest
import scipy.sparse as sp

from av_foundation.compiled import vectorised
from av_foundation.params import CONTROLLERS, thesis_preset
from lpv_mpc_controller import kernels, qp_layout as QL
from lpv_mpc_controller.formulations import FORMULATIONS, formulation
from lpv_mpc_controller.mpc import MPC
from lpv_mpc_controller.qp_solver import CONVERGED, SOLVED, OsqpSolver

# each soft family's constrained quantity q(Vx, Vy, Vx'), its limit and side, written out here
# independently of qp_layout: q >= limit (lower) or q <= limit
C = thesis_preset("u_shape").constraints
PHYSICAL = {
    "vx_lo": (lambda vx, vy, a: vx, C.vx_min, True),
    "vx_hi": (lambda vx, vy, a: vx, C.vx_max, False),
    "vy_hi": (lambda vx, vy, a: vy - C.vy_ratio * vx, 0.0, False),
    "vy_lo": (lambda vx, vy, a: vy + C.vy_ratio * vx, 0.0, True),
    "accel_lo": (lambda vx, vy, a: a, C.accel_min, True),
    "accel_hi": (lambda vx, vy, a: a, C.accel_max, False),
}


def test_soft_families_are_the_constraints_they_name():
    """Row (linear in the sensitivities), bound (limit less the free response) and side of every
    soft family, and the slack that relaxes it (one per group, named in SLACKS)."""
    assert [f.name for f in QL.SOFT] == list(PHYSICAL)
    lim = np.array(QL.limits_vector(C, 0.05, 0))
    rng = np.random.default_rng(3)
    vx, vy, acc = rng.uniform(-5, 40, 50), rng.uniform(-5, 5, 50), rng.uniform(-6, 3, 50)
    g = rng.normal(size=(3, 50))
    bounds = vectorised(QL.soft_bounds)(vx, vy, acc, lim)  # the kernels' source, on arrays
    coefs = vectorised(QL.soft_coefficients)(g[0], g[1], g[2], C.vy_ratio)
    for k, fam in enumerate(QL.SOFT):
        q, limit, lower = PHYSICAL[fam.name]
        assert fam.lower == lower and QL.SOFT_LOWER[k] == lower and fam.sign == (1.0 if lower else -1.0)
        assert np.allclose(bounds[k], limit - q(vx, vy, acc), rtol=0, atol=1e-12), fam.name
        assert np.allclose(coefs[k], q(g[0], g[1], g[2]), rtol=0, atol=1e-12), fam.name
        assert QL.SLACKS[fam.slack] == fam.name.split("_")[0]


def test_built_qp_follows_the_layout():
    """OSQP's matrices of a real MPC: the families' rows, their decision entries (lower
    block-triangular), the slacks' signs, apos and the row starts the kernels read."""
    cfg = thesis_preset("u_shape", "lpv")
    m = MPC(cfg)
    L = m.layout
    N, Nc, nd = L.N, L.Nc, L.nd
    assert L.m == nd + Nc + QL.N_SOFT * N and L.nz == nd + len(QL.SLACKS)
    assert list(m.ws.rows) == list(L.row_starts) and L.row_starts[-1] == L.m
    A = L.constraint_matrix(m.Mt).tocsr()
    box, delta = L.rows(QL.ROW_BOX), L.rows(QL.ROW_DELTA)
    assert np.array_equal(A[box].toarray(), np.hstack([np.eye(nd), np.zeros((nd, L.n_slack))]))
    for j in range(Nc):  # the steering angle after j + 1 increments
        row = A[delta.start + j].toarray()[0]
        assert np.flatnonzero(row).tolist() == list(range(0, 2 * (j + 1), 2))
        assert np.allclose(row[0:2 * (j + 1):2], cfg.constraints.ddelta_max)
    pattern = sp.csc_matrix((np.ones(L.nA), L.constraint_matrix(m.Mt).indices,
                             L.constraint_matrix(m.Mt).indptr), shape=(L.m, L.nz)).toarray()
    for k, fam in enumerate(QL.SOFT):
        rows = L.soft_rows(k)
        assert rows.stop - rows.start == N
        slack = A[rows].toarray()[:, nd:]
        assert np.all(slack[:, fam.slack] == fam.sign)
        assert np.all(np.delete(slack, fam.slack, axis=1) == 0.0)
        for i in range(N):
            assert np.flatnonzero(pattern[rows.start + i, :nd]).tolist() == list(range(L.ncols[i]))
            assert np.all(L.apos[k, i, L.ncols[i]:] == -1)
            cols = np.arange(L.ncols[i])
            assert np.array_equal(L.A_idx[L.apos[k, i, cols]], cols * L.m + rows.start + i)
    lo, up = m.l.copy(), m.u.copy()
    x0 = np.array([15.0, 0.1, 0.05, 0.01, 0.0, 0.0])
    m.step(x0, np.array([0.01, 0.2]), np.tile(x0, (N, 1)))
    for k, fam in enumerate(QL.SOFT):  # the step writes each family's bounded side only
        rows = L.soft_rows(k)
        unbounded = m.u[rows] if fam.lower else m.l[rows]
        assert np.all(np.abs(unbounded) >= QL.INF) and np.all(np.abs((m.l if fam.lower else m.u)[rows]) < QL.INF)
    assert np.array_equal(m.l[box], lo[box]) and np.array_equal(m.u[box], up[box])


def test_formulations_are_chosen_once_from_the_config_string():
    assert set(FORMULATIONS) == set(CONTROLLERS)
    for name in CONTROLLERS:
        f = formulation(name)
        assert f.name == name and MPC(thesis_preset("ramp", name)).form is f
    codes = [f.kernel_code for f in FORMULATIONS.values() if f.kernel_code is not None]
    assert sorted(codes) == sorted({kernels.MODEL_LPV, kernels.MODEL_LPV_THESIS, kernels.MODEL_LTV, kernels.MODEL_LTI})
    assert [n for n, f in FORMULATIONS.items() if f.iterates] == ["nmpc"]
    assert [n for n, f in FORMULATIONS.items() if f.fixed_model] == ["lti"]
    assert [n for n, f in FORMULATIONS.items() if f.heading] == ["lpv"]
    with pytest.raises(ValueError, match="unknown formulation"):
        formulation("pid")


@pytest.mark.parametrize("public_api", [False, True])
def test_osqp_adapter_solves_a_small_qp(public_api):
    """setup / update / warm_start / solve on min (z0 - 1)^2 + (z1 + 2)^2, |z| <= 1, then on new
    values (z0 + z1 <= 0 tightened): the known optima, class solved."""
    s = thesis_preset("ramp").mpc
    P = sp.csc_matrix(np.triu(2.0 * np.eye(2)))
    A = sp.csc_matrix(np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    q, lo, up = np.array([-2.0, 4.0]), np.array([-1.0, -1.0, -1e30]), np.array([1.0, 1.0, 1e30])
    Px, Ax, x0 = P.data.copy(), A.data.copy(), np.zeros(2)
    qp = OsqpSolver(s)
    qp.setup(P, q, A, lo, up, Px, Ax, x0)
    if public_api:
        qp.ext = None
        qp.bind()
    qp.update()
    qp.warm_start()
    r = qp.solve()
    assert r.status_class == SOLVED and r.usable and r.iterations > 0
    assert np.allclose(r.x, [1.0, -1.0], atol=1e-4)
    q[:] = [-4.0, -4.0]  # optimum (2, 2) without limits: now z0 + z1 <= 0.5 binds at (0.25, 0.25)
    up[2] = 0.5
    x0[:] = r.x
    qp.update()
    qp.warm_start()
    r = qp.solve()
    assert r.status_class in CONVERGED and np.allclose(r.x, [0.25, 0.25], atol=1e-4)
