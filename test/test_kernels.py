"""The compiled kernels (numba) against the numpy reference implementation of the same step."""
import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from av_foundation.params import CONTROLLERS, thesis_preset
from lpv_mpc_av.sim import simulate
from lpv_mpc_controller import kernels
from lpv_mpc_controller.core import ControllerCore
from lpv_mpc_controller.mpc import MPC
from av_foundation.references import make_reference
from reference_publisher.sampling import sample_waypoints

needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba not installed")
QP_DATA = ("q", "l", "u", "Px", "Ax", "_z0", "xf", "Gs")


def states_along(scenario, formulation, n=12, seed=0):
    """(state, u_prev, ref, prev plan) at n points of a closed-loop run, perturbed."""
    cfg = thesis_preset(scenario, formulation)
    core = ControllerCore(cfg)
    wp = sample_waypoints(make_reference(scenario), 0, 4000, cfg.mpc.ts_ns)
    rng = np.random.default_rng(seed)
    x = make_reference(scenario).initial_state()
    out = []
    for k in range(60 * n):
        cmd = core.compute(k * cfg.mpc.ts_ns, x, wp)
        if k % 60 == 30:
            m = core.mpc
            xp = x + rng.normal(0.0, [0.3, 0.1, 0.05, 0.02, 0.3, 0.3])
            out.append((xp, core.u_prev.copy(), cmd.ref, m.prev_x_pred, m.prev_u_plan, m.prev_du))
        if cmd.result is None:  # refused: the open-loop prediction left the state domain
            s = make_reference(scenario).sample([(k + 1) * cfg.mpc.ts])  # (lpv-thesis diverges): restart on the path
            x = np.array([s.v[0], 0.0, s.psi[0], s.psidot[0], s.x[0], s.y[0]])
        else:
            x = cmd.result.x_pred[1]
    return cfg, out


def load(mpc, prev):
    mpc.prev_x_pred, mpc.prev_u_plan, mpc.prev_du = (None if a is None else a.copy() for a in prev)


@needs_numba
@pytest.mark.parametrize("formulation", CONTROLLERS)
@pytest.mark.parametrize("scenario", ["parabola", "u_shape"])
def test_compiled_qp_data_equals_numpy_reference(scenario, formulation):
    """Same model, condensed QP (Hessian, gradient, rows, bounds, warm start) and plan."""
    cfg, points = states_along(scenario, formulation)
    if formulation == "nmpc":  # one QP per step: later ones depend on OSQP's rounding
        cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, nmpc_max_iter=1))
    fast, ref_impl = MPC(cfg, compiled=True), MPC(cfg, compiled=False)
    if formulation == "lti":
        for m in (fast, ref_impl):
            m.set_operating_point([15.0, 0, 0, 0, 0, 0], [0.0, 0.2])
    for x, u_prev, ref, *prev in points:
        for m in (fast, ref_impl):
            load(m, prev)
            m.step(x, u_prev, ref)
        for name in QP_DATA:
            a, b = getattr(fast, name), getattr(ref_impl, name)
            scale = max(1.0, float(np.max(np.abs(b[np.abs(b) < 1e29]))))
            assert np.allclose(a, b, rtol=0, atol=1e-9 * scale), (name, float(np.max(np.abs(a - b))))
        for name in ("A", "B", "cvec"):
            assert np.allclose(getattr(fast, name), getattr(ref_impl, name), rtol=0, atol=1e-12), name


@needs_numba
def test_compiled_plan_from_one_solution_equals_numpy():
    """finish(): increments, inputs, predictions and slacks from the same QP solution."""
    cfg, points = states_along("u_shape", "lpv", n=3)
    fast, ref_impl = MPC(cfg, compiled=True), MPC(cfg, compiled=False)
    x, u_prev, ref, *prev = points[-1]
    load(fast, prev)
    r = fast.step(x, u_prev, ref)
    ref_impl.Gs[:], ref_impl.xf[:] = fast.Gs, fast.xf
    r2 = ref_impl._finish(fast._qp.result(), np.asarray(u_prev, float), 0.0, 0, 0.0, 0.0, 1)
    for name in ("du_plan", "u_plan", "x_pred", "slack", "u"):
        assert np.allclose(getattr(r, name), getattr(r2, name), rtol=0, atol=1e-12), name


@needs_numba
def test_dense_branch_when_the_model_breaks_the_sparsity_pattern():
    """A model with entries outside the bicycle pattern is multiplied in full, not truncated."""
    cfg = thesis_preset("u_shape", "ltv")
    rng = np.random.default_rng(5)
    fast, ref_impl = MPC(cfg, compiled=True), MPC(cfg, compiled=False)
    Ad = np.eye(6) + 0.05 * rng.normal(size=(6, 6))  # dense: every entry non-zero
    Bd = 0.05 * rng.normal(size=(6, 2))
    c = 0.01 * rng.normal(size=6)
    x0 = np.array([15.0, 0.1, 0.2, 0.01, 3.0, -2.0])
    ref = np.tile(x0, (cfg.mpc.horizon, 1))
    warm = 0.5 * rng.normal(size=(cfg.mpc.control_horizon, 2)) * [cfg.constraints.ddelta_max, cfg.constraints.daccel_max]
    for m in (fast, ref_impl):
        m.A[:], m.B[:], m.cvec[:] = Ad, Bd, c
        if m.compiled:
            kernels.assemble(m.ws.f, m.ws.i, x0, np.array([0.01, 0.2]), ref, warm)
        else:
            m._assemble_numpy(x0, np.array([0.01, 0.2]), ref, warm)
    for name in QP_DATA:
        a, b = getattr(fast, name), getattr(ref_impl, name)
        assert np.allclose(a, b, rtol=1e-10, atol=1e-10), name


@needs_numba
def test_compiled_and_numpy_closed_loops_agree():
    """The whole closed loop: same tracking to well within the solver tolerance's effect."""
    ref = make_reference("parabola")
    cfg = thesis_preset("parabola", "lpv")
    import lpv_mpc_controller.core as core_mod
    a = simulate(ref, cfg, duration=20)
    orig = core_mod.MPC
    core_mod.MPC = lambda c: orig(c, compiled=False)
    try:
        b = simulate(ref, cfg, duration=20)
    finally:
        core_mod.MPC = orig
    assert np.max(np.abs(a.states - b.states)) < 1e-3
    assert abs(a.metrics["cross_track_max_m"] - b.metrics["cross_track_max_m"]) < 1e-4


def test_numpy_path_is_selected_by_the_environment():
    """LPV_MPC_KERNELS=numpy (or a missing numba) gives the numpy path, which runs a closed loop."""
    code = ("from lpv_mpc_controller import kernels; from lpv_mpc_controller.mpc import MPC; "
            "from av_foundation.params import thesis_preset; from lpv_mpc_av.sim import simulate; "
            "from av_foundation.references import make_reference; "
            "m = MPC(thesis_preset('ramp', 'lpv')); "
            "r = simulate(make_reference('ramp'), thesis_preset('ramp', 'lpv'), duration=2.0); "
            "print(kernels.AVAILABLE, m.compiled, r.qp_failures, r.metrics['cross_track_max_m'] < 1e-3)")
    env = dict(os.environ, LPV_MPC_KERNELS="numpy")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False", "0", "True"]
    bad = subprocess.run([sys.executable, "-c", code.replace("thesis_preset('ramp', 'lpv'))", "thesis_preset('ramp', 'lpv'), compiled=True)", 1)],
                         env=env, capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "numba is not available" in bad.stderr


@needs_numba
def test_compiled_rollout_equals_numpy_rollout():
    """nmpc's nonlinear Euler rollout (Vx clamped inside f), including a plan that brakes below vx_min."""
    cfg = thesis_preset("u_shape", "nmpc")
    fast, ref_impl = MPC(cfg, compiled=True), MPC(cfg, compiled=False)
    rng = np.random.default_rng(2)
    u_plan = np.column_stack([rng.uniform(-0.3, 0.3, cfg.mpc.horizon), np.full(cfg.mpc.horizon, -4.0)])
    x0 = np.array([1.5, 0.2, 0.3, 0.05, 10.0, -3.0])
    a, b = fast._rollout(x0, u_plan), ref_impl._rollout(x0, u_plan)
    assert a[-1, 0] < cfg.constraints.vx_min  # the clamp was exercised
    assert np.allclose(a, b, rtol=0, atol=1e-12)


@needs_numba
def test_weights_changed_at_run_time_reach_the_compiled_qp():
    """set_weights (the node's `ros2 param set`) writes the workspace the kernels read."""
    from av_foundation.params import Weights
    cfg, points = states_along("parabola", "lpv", n=2)
    fast, ref_impl = MPC(cfg, compiled=True), MPC(cfg, compiled=False)
    w = Weights(q=(1.0, 2.0, 3.0, 0.5, 80.0, 20.0), r=(0.1, 5.0))
    x, u_prev, ref, *prev = points[-1]
    before = None
    for m in (fast, ref_impl):
        load(m, prev)
        m.step(x, u_prev, ref)
        before = fast.Px.copy() if m is fast else before
        m.set_weights(w)
        load(m, prev)
        m.step(x, u_prev, ref)
    assert not np.allclose(before, fast.Px)  # the new weights changed the Hessian
    for name in ("Px", "q"):
        b = getattr(ref_impl, name)
        assert np.allclose(getattr(fast, name), b, rtol=0, atol=1e-9 * max(1.0, float(np.max(np.abs(b))))), name


@needs_numba
@pytest.mark.parametrize("disc", ["rk4", "zoh"])
@pytest.mark.parametrize("formulation", CONTROLLERS)
def test_compiled_equals_numpy_for_each_discretisation(formulation, disc):
    """rk4 / zoh (model.discretise and its numpy twin model.discretise_arrays): same model and QP
    data from both paths; the denser Ad takes the kernels' full product (_off_pattern)."""
    cfg, points = states_along("u_shape", formulation, n=4)
    cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, discretisation=disc, nmpc_max_iter=1))
    fast, ref_impl = MPC(cfg, compiled=True), MPC(cfg, compiled=False)
    if formulation == "lti":
        for m in (fast, ref_impl):
            m.set_operating_point([15.0, 0, 0, 0, 0, 0], [0.0, 0.2])
    for x, u_prev, ref, *prev in points:
        for m in (fast, ref_impl):
            load(m, prev)
            m.step(x, u_prev, ref)
        for name in QP_DATA + ("A", "B", "cvec"):
            a, b = getattr(fast, name), getattr(ref_impl, name)
            scale = max(1.0, float(np.max(np.abs(b[np.abs(b) < 1e29]))))
            assert np.allclose(a, b, rtol=0, atol=1e-9 * scale), (name, float(np.max(np.abs(a - b))))
        assert fast.A[0, 2, 1] != 0.0 and kernels._off_pattern(fast.A[0])  # denser than Euler's


@needs_numba
@pytest.mark.parametrize("disc", ["rk4", "zoh"])
def test_compiled_rollout_equals_numpy_rollout_for_each_discretisation(disc):
    """nmpc's rollout with rk4 (classical RK4 of f) and zoh (exact step of the local affine model),
    Vx clamped inside f, including a plan that brakes below vx_min."""
    cfg = thesis_preset("u_shape", "nmpc")
    cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, discretisation=disc))
    fast, ref_impl = MPC(cfg, compiled=True), MPC(cfg, compiled=False)
    rng = np.random.default_rng(2)
    u_plan = np.column_stack([rng.uniform(-0.3, 0.3, cfg.mpc.horizon), np.full(cfg.mpc.horizon, -4.0)])
    x0 = np.array([1.5, 0.2, 0.3, 0.05, 10.0, -3.0])
    a, b = fast._rollout(x0, u_plan), ref_impl._rollout(x0, u_plan)
    assert a[-1, 0] < cfg.constraints.vx_min  # the clamp was exercised
    assert np.allclose(a, b, rtol=0, atol=1e-11)
    euler = MPC(thesis_preset("u_shape", "nmpc"), compiled=True)._rollout(x0, u_plan)
    assert np.max(np.abs(a - euler)) > 1e-4  # the discretisation reached the rollout


@needs_numba
@pytest.mark.parametrize("formulation", CONTROLLERS)
def test_compiled_equals_numpy_with_servo_and_disturbance(formulation):
    """The steering servo in the prediction (servo_tau) and the disturbance in the affine term: the
    compiled and the numpy paths build the same QP, and both differ from the QP without them."""
    cfg, points = states_along("u_shape", formulation, n=4)
    mpc = dataclasses.replace(cfg.mpc, servo_tau=0.08, nmpc_max_iter=1 if formulation == "nmpc" else cfg.mpc.nmpc_max_iter)
    cfg = cfg.replace(mpc=mpc)
    fast, ref_impl = MPC(cfg, compiled=True), MPC(cfg, compiled=False)
    plain = MPC(cfg.replace(mpc=dataclasses.replace(mpc, servo_tau=0.0)), compiled=False)
    if formulation == "lti":
        for m in (fast, ref_impl, plain):
            m.set_operating_point([15.0, 0, 0, 0, 0, 0], [0.0, 0.2])
    dist = (0.3, -0.2, 0.05)
    for x, u_prev, ref, *prev in points:
        for m in (fast, ref_impl):
            load(m, prev)
            m.set_disturbance(dist)
            m.step(x, u_prev, ref, servo0=u_prev[0] + 0.01)
        load(plain, prev)
        plain.step(x, u_prev, ref)
        for name in QP_DATA:
            a, b = getattr(fast, name), getattr(ref_impl, name)
            scale = max(1.0, float(np.max(np.abs(b[np.abs(b) < 1e29]))))
            assert np.allclose(a, b, rtol=0, atol=1e-9 * scale), (name, float(np.max(np.abs(a - b))))
        for name in ("A", "B", "cvec"):
            assert np.allclose(getattr(fast, name), getattr(ref_impl, name), rtol=0, atol=1e-12), name
        assert not np.allclose(fast.xf, plain.xf, rtol=0, atol=1e-6)
        assert not np.allclose(fast.Gs, plain.Gs, rtol=0, atol=1e-6)
