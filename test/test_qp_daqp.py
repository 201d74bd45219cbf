"""The DAQP path (``qp_solver: daqp``, lpv_mpc_controller/qp_daqp.py): closed loops as good as
OSQP's on every formulation, its plan the QP's exact optimum (checked against the KKT conditions
of the QP rebuilt from OSQP's sparse data, not from DAQP's dense arrays), an infeasible QP as a
fallback, warm start equal to cold, and the iteration cap as a budget step."""
import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from av_foundation.params import CONTROLLERS, MPCSettings, ParameterError, default_controller_config, thesis_preset
from av_foundation.references import make_reference
from lpv_mpc_av.sim import simulate
from lpv_mpc_controller.mpc import MPC
from lpv_mpc_controller.qp_solver import BUDGET, FALLBACK, SOLVED

pytest.importorskip("daqp")


def with_solver(cfg, solver, **kw):
    return cfg.replace(mpc=dataclasses.replace(cfg.mpc, qp_solver=solver, **kw))


def test_qp_solver_is_validated():
    assert MPCSettings().qp_solver == "osqp"  # the default golden pins
    assert MPCSettings(qp_solver="daqp").qp_solver == "daqp"
    for bad in ("DAQP", "qpoases", 1, None):
        with pytest.raises(ParameterError, match="qp_solver"):
            MPCSettings(qp_solver=bad)


# u_shape (thesis preset, Np = Nc = 10) on every formulation; the lane change with the shipped
# weights (Np = 30, Nc = 15) where a formulation tracks it (lpv-thesis does not, on either solver)
CASES = [("u_shape", f) for f in CONTROLLERS] + [("lane_change", f) for f in ("lpv", "ltv", "nmpc")]


@pytest.mark.parametrize("scenario,form", CASES)
def test_daqp_tracks_as_well_as_osqp(scenario, form):
    base = thesis_preset(scenario, form) if scenario == "u_shape" else \
        default_controller_config().replace(formulation=form)
    duration = 40.0 if scenario == "u_shape" else None
    m = {s: simulate(make_reference(scenario), with_solver(base, s), duration=duration) for s in ("osqp", "daqp")}
    o, d = m["osqp"].metrics, m["daqp"].metrics
    assert not m["daqp"].aborted and d["qp_failures"] == 0
    assert m["daqp"].class_counts()["qp_solved"] == len(m["daqp"].states) - 1  # every step optimal
    assert d["cross_track_max_m"] <= 1.05 * o["cross_track_max_m"] + 1e-3, (d, o)
    assert d["cross_track_rms_m"] <= 1.05 * o["cross_track_rms_m"] + 1e-4, (d, o)
    assert max(d["max_violation"].values()) < 1e-6, d["max_violation"]


def ref_states(ref, t):
    """Reference states (Vx = speed, Vy = 0, psi, psidot, X, Y) at the times t."""
    r = ref.sample(t)
    return np.column_stack([r.v, np.zeros_like(r.v), r.psi, r.psidot, r.x, r.y])


def _u_shape_qps(form="lpv", steps=120, **kw):
    """A daqp MPC at the U-shape's turn, started off the reference (its own plan applied, the
    state the reference's plus an offset), yielding after each step."""
    cfg = with_solver(thesis_preset("u_shape", form), "daqp", **kw)
    mpc = MPC(cfg)
    ref = make_reference("u_shape")
    N, ts = mpc.N, mpc.ts
    u = np.zeros(2)
    for k in range(steps):
        t = 38.0 + k * ts  # the turn starts at 40 s
        x0 = ref_states(ref, t)[0] + np.array([0.0, 0.0, 0.02, 0.0, 0.3, -0.2])
        r = mpc.step(x0, u, ref_states(ref, t + ts * np.arange(1, N + 1)))
        u = r.u
        yield mpc, r


def _sparse_qp(mpc):
    """The QP as OSQP gets it (the layout's CSC patterns with the values Px, Ax), densified here."""
    L = mpc.layout
    P = L.hessian(mpc.P).copy()  # pattern only; values from Px
    P.data[:] = mpc.Px
    A = L.constraint_matrix(mpc.Mt).copy()
    A.data[:] = mpc.Ax
    P = P.toarray()
    return P + np.triu(P, 1).T, sp.csc_matrix(A).toarray(), mpc.q.copy(), mpc.l.copy(), mpc.u.copy()


def _kkt_optimum(P, A, q, lo, up, x, tol=1e-9):
    """The optimum of the equality-constrained QP on the rows x holds at a bound (to tol), from
    the KKT system; with the multipliers' signs and the other rows' feasibility checked, this
    is the QP's unique optimum. Returns it and the number of active rows."""
    r = A @ x
    at_lo, at_up = np.abs(r - lo) <= tol, np.abs(r - up) <= tol
    act = np.flatnonzero(at_lo | at_up)
    n, k = P.shape[0], act.size
    K = np.block([[P, A[act].T], [A[act], np.zeros((k, k))]])
    rhs = np.concatenate([-q, np.where(at_lo[act], lo[act], up[act])])
    sol = np.linalg.solve(K, rhs)
    z, lam = sol[:n], sol[n:]
    # stationarity P z + q + A' lam = 0: lam > 0 pushes against an upper bound, < 0 a lower one
    assert np.all(lam[at_up[act] & ~at_lo[act]] >= -1e-9) and np.all(lam[at_lo[act] & ~at_up[act]] <= 1e-9), lam
    rz = A @ z
    assert np.all(rz >= lo - 1e-9) and np.all(rz <= up + 1e-9)
    return z, k


def test_daqp_plan_is_the_exact_optimum_of_the_qp():
    """The dense data DAQP solved equals the sparse QP, and its solution satisfies that QP's KKT
    conditions to 1e-8, on QPs with constraints active (the turn: steering-rate limits)."""
    n_active = 0
    for mpc, r in _u_shape_qps(steps=60):
        assert r.status_class == SOLVED
        z = mpc._qp.result().x
        P, A, q, lo, up = _sparse_qp(mpc)
        H, f, Ad, blo, bup, _ = mpc._qp.data
        nd = mpc.nd
        assert np.allclose(H, P, rtol=0, atol=1e-12) and np.array_equal(f, q)
        assert np.allclose(Ad, A[nd:], rtol=0, atol=1e-12) and np.array_equal(A[:nd, :nd], np.eye(nd))
        assert np.array_equal(blo, lo) and np.array_equal(bup, up)
        zk, active = _kkt_optimum(P, A, q, lo, up, z)
        assert np.max(np.abs(zk - z)) < 1e-8
        n_active += active
    assert n_active > 0  # the check saw active constraints, not only unconstrained optima


def test_numpy_path_builds_the_same_dense_qp():
    cfg = with_solver(thesis_preset("u_shape", "lpv"), "daqp")
    fast, slow = MPC(cfg), MPC(cfg, compiled=False)
    ref = make_reference("u_shape")
    x0 = ref_states(ref, 41.0)[0] + np.array([0.0, 0.0, 0.02, 0.0, 0.3, -0.2])
    refs = ref_states(ref, 41.0 + fast.ts * np.arange(1, fast.N + 1))
    a, b = fast.step(x0, np.zeros(2), refs), slow.step(x0, np.zeros(2), refs)
    for x, y in zip(fast._qp.data[:5], slow._qp.data[:5]):
        assert np.allclose(x, y, rtol=0, atol=1e-9)
    assert np.allclose(a.u_plan, b.u_plan, rtol=0, atol=1e-9)


def test_infeasible_qp_is_a_fallback_not_an_exception():
    """A previous steering angle beyond delta_max by more than Nc steering-rate steps: the hard
    steering rows cannot hold. DAQP says infeasible; the step answers with the fallback plan."""
    cfg = with_solver(thesis_preset("u_shape", "lpv"), "daqp")
    mpc = MPC(cfg)
    c = cfg.constraints
    u_prev = np.array([c.delta_max + (mpc.Nc + 2) * c.ddelta_max, 0.0])
    x0 = np.array([10.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    ref = np.zeros((mpc.N, 6))
    ref[:, 0] = 10.0
    ref[:, 4] = 10.0 * mpc.ts * np.arange(1, mpc.N + 1)
    r = mpc.step(x0, u_prev, ref)
    assert r.status_class == FALLBACK and not r.solved and r.status.startswith("fallback: infeasible")
    assert mpc.qp_failures == 1 and np.all(np.isfinite(r.u))
    assert abs(r.u[0]) <= c.delta_max  # the fallback plan is clipped to the hard limit
    # the next, feasible QP is solved (the failed working set did not carry over)
    assert mpc.step(x0, np.zeros(2), ref).status_class == SOLVED


def test_warm_start_gives_the_solution_of_a_cold_start():
    """Each QP solved again from no working set (reset) gives the warm-started solution; the
    warm start is used (fewer iterations over the run)."""
    warm_iters = cold_iters = 0
    for mpc, r in _u_shape_qps(steps=60):
        z_warm = mpc._qp.result().x.copy()
        warm_iters += r.qp_iterations
        qp = mpc._qp
        qp.reset()
        qp.update()
        qp.warm_start()
        cold = qp.solve()
        assert cold.status_class == SOLVED
        cold_iters += cold.iterations
        assert np.max(np.abs(cold.x - z_warm)) < 1e-9
    assert warm_iters < cold_iters, (warm_iters, cold_iters)


def test_iteration_cap_is_a_budget_step():
    """max_iter caps DAQP's iterations: a QP that needs more gives the budget class and the shifted
    previous plan (a dual active-set iterate is not a plan)."""
    budget = 0
    for mpc, r in _u_shape_qps(steps=40, max_iter=10):
        if r.status_class == BUDGET:
            budget += 1
            assert r.solved and "shifted plan" in r.status and r.qp_iterations <= 10
        else:
            assert r.status_class == SOLVED
    assert budget > 0


def test_qp_solver_is_a_shipped_read_only_parameter_and_a_cli_option():
    import argparse

    from av_foundation.params import QP_SOLVERS, config_path, controller_config_from_params, load_ros_params
    from av_foundation.ros import params as RP
    from lpv_mpc_av import sim_cli
    spec = {s.name: s for s in RP.controller_specs()}["qp_solver"]
    assert spec.read_only and spec.kind == "string" and spec.choices == QP_SOLVERS == ("osqp", "daqp")
    shipped = load_ros_params(config_path("controller.yaml"), "controller")
    assert shipped["qp_solver"] == spec.default == MPCSettings().qp_solver == "osqp"
    assert controller_config_from_params({**shipped, "qp_solver": "daqp"}).mpc.qp_solver == "daqp"
    p = argparse.ArgumentParser()
    sim_cli.configure_parser(p)
    for argv, want in (([], "osqp"), (["--qp-solver", "daqp"], "daqp"), (["--qp-solver", "osqp"], "osqp")):
        args = p.parse_args(["--scenario", "u_shape", "--out", "x"] + argv)
        assert sim_cli.build_config(args, "lpv")[0].mpc.qp_solver == want
    with pytest.raises(SystemExit):
        p.parse_args(["--scenario", "u_shape", "--out", "x", "--qp-solver", "qpoases"])
    cfg = with_solver(thesis_preset("u_shape", "lpv"), "daqp")
    assert type(MPC(cfg)._qp).__name__ == "DaqpSolver" and type(MPC(thesis_preset("u_shape"))._qp).__name__ == "OsqpSolver"


def test_time_budget_is_daqps_time_limit():
    """Real-time mode: DAQP's time_limit is the share of the step budget OSQP gets; offline none
    (0); nmpc's setter changes it for the next QP."""
    from lpv_mpc_controller.qp_solver import osqp_time_limit
    cfg = with_solver(thesis_preset("u_shape", "nmpc"), "daqp")
    rt, off = MPC(cfg, realtime=True), MPC(cfg)
    assert rt._qp.solver.settings["time_limit"] == pytest.approx(osqp_time_limit(cfg.mpc.time_budget * cfg.mpc.ts))
    assert off._qp.solver.settings["time_limit"] == 0.0
    rt._qp.time_limit_setter()(1e-3)
    assert rt._qp.solver.settings["time_limit"] == pytest.approx(1e-3)
    assert rt._qp.solver.settings["iter_limit"] == cfg.mpc.max_iter
