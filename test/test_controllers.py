"""Closed-loop acceptance of every formulation (thesis setting), solver behaviour and fallbacks."""
import math

import numpy as np
import osqp
import pytest

from av_foundation.params import ControllerConfig, MPCSettings, thesis_preset
from lpv_mpc_av.sim import simulate
from lpv_mpc_controller.core import ERROR, WARN, ControllerCore
from lpv_mpc_controller.mpc import MPC
from av_foundation.references import make_reference
from av_foundation.waypoints import Waypoints
from reference_publisher.sampling import sample_waypoints

SCENARIOS = ("ramp", "parabola", "u_shape")
_RUNS = {}


def run(scenario, formulation):
    key = (scenario, formulation)
    if key not in _RUNS:
        _RUNS[key] = simulate(make_reference(scenario), thesis_preset(scenario, formulation))
    return _RUNS[key]


@pytest.mark.parametrize("scenario,limit", [("ramp", 0.01), ("parabola", 0.01), ("u_shape", 0.15)])
def test_lpv_tracks_thesis_scenarios(scenario, limit):
    r = run(scenario, "lpv")
    m = r.metrics
    assert not r.aborted
    assert m["cross_track_max_m"] < limit, m
    assert m["qp_failures"] == 0
    # no constraint violated beyond solver tolerance
    assert max(m["max_violation"].values()) < 1e-4, m["max_violation"]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_nmpc_and_ltv_track_as_well_as_lpv(scenario):
    lpv = run(scenario, "lpv").metrics
    for formulation, tol in (("nmpc", 1.10), ("ltv", 1.25)):
        m = run(scenario, formulation).metrics
        assert m["cross_track_max_m"] <= tol * lpv["cross_track_max_m"] + 1e-3, (formulation, m, lpv)
        assert m["cross_track_rms_m"] <= tol * lpv["cross_track_rms_m"] + 1e-3, (formulation, m, lpv)


def test_linear_mpc_loses_the_u_shape_but_tracks_the_ramp():
    assert run("ramp", "lti").metrics["cross_track_max_m"] < 0.01
    parabola = run("parabola", "lti").metrics["cross_track_max_m"]
    assert parabola > 10 * run("parabola", "lpv").metrics["cross_track_max_m"]
    u = run("u_shape", "lti")
    assert u.metrics["cross_track_max_m"] > 4.4  # the thesis reports up to 4.4 m for linear MPC
    assert u.metrics["cross_track_max_m"] > 20 * run("u_shape", "lpv").metrics["cross_track_max_m"]


def test_closed_loop_is_deterministic():
    a = simulate(make_reference("parabola"), thesis_preset("parabola", "lpv"), duration=10)
    b = simulate(make_reference("parabola"), thesis_preset("parabola", "lpv"), duration=10)
    assert np.array_equal(a.states, b.states) and np.array_equal(a.inputs, b.inputs)


def test_osqp_is_set_up_once_and_only_updated(monkeypatch):
    from lpv_mpc_controller import qp_solver
    calls = {"setup": 0, "update": 0, "sizes": set()}
    real_setup, real_bind = osqp.OSQP.setup, qp_solver.OsqpSolver.bind

    def setup(self, *a, **k):
        calls["setup"] += 1
        return real_setup(self, *a, **k)

    def bind(self):  # spy on the matrix update of the solver adapter's calls
        real_bind(self)
        real_update = self.update_mat

        def update_mat(Px, Pi, Ax, Ai):
            calls["update"] += 1
            # values only (no new sparsity), from the same arrays written in place
            calls["sizes"].add((Px.size, Ax.size, Pi, Ai, id(Px), id(Ax)))
            return real_update(Px, Pi, Ax, Ai)
        self.update_mat = update_mat

    monkeypatch.setattr(osqp.OSQP, "setup", setup)
    monkeypatch.setattr(qp_solver.OsqpSolver, "bind", bind)
    for f in ("lpv", "nmpc"):
        calls.update(setup=0, update=0, sizes=set())
        r = simulate(make_reference("ramp"), thesis_preset("ramp", f), duration=2.0)
        assert calls["setup"] == 1 and calls["update"] >= len(r.inputs) and len(calls["sizes"]) == 1


def test_iteration_cap_gives_the_best_iterate_within_the_hard_limits():
    """A QP stopped by the iteration cap (or the time budget) uses its last iterate, clipped to
    the hard limits, counted as 'budget' (not as a failure), never a NaN."""
    cfg = thesis_preset("parabola", "lpv")
    cfg = cfg.replace(mpc=MPCSettings(max_iter=10, eps_abs=1e-9, eps_rel=1e-9))
    r = simulate(make_reference("parabola"), cfg, duration=3.0)
    assert r.qp_failures == 0 and r.metrics["qp_budget"] > 0
    assert r.metrics["qp_budget"] + r.metrics["qp_solved"] + r.metrics["qp_inaccurate"] == len(r.inputs)
    assert np.all(np.isfinite(r.inputs))
    c = cfg.constraints
    assert np.all(np.abs(r.inputs[:, 0]) <= c.delta_max + 1e-12)
    assert np.all(np.abs(np.diff(r.inputs[:, 0])) <= c.ddelta_max + 1e-9)


def test_infeasible_state_constraints_stay_soft():
    """Start far below the Vx bound: the QP stays feasible (slack), inputs respect hard limits."""
    cfg = thesis_preset("ramp", "lpv")
    core = ControllerCore(cfg)
    wp = sample_waypoints(make_reference("ramp"), 0, 100, cfg.mpc.ts_ns)
    x = np.array([0.9, 0.5, math.pi / 4, 0.0, 0.0, 0.0])  # Vx < vx_min and |Vy| > 0.1 Vx
    cmd = core.compute(0, x, wp)
    assert cmd.result is not None and cmd.result.solved and np.all(np.isfinite(cmd.u))
    assert cmd.result.slack.max() > 0  # the soft constraints were relaxed, not the inputs


def make_core():
    cfg = thesis_preset("ramp", "lpv")
    wp = sample_waypoints(make_reference("ramp"), 0, 400, cfg.mpc.ts_ns)
    return ControllerCore(cfg), wp, make_reference("ramp").initial_state()


def test_bad_inputs_give_safe_finite_commands():
    core, wp, x0 = make_core()
    ok = core.compute(0, x0, wp)
    assert ok.level == 0 and not ok.safe
    bad = x0.copy()
    bad[3] = np.nan
    cmd = core.compute(50_000_000, bad, wp)
    assert cmd.safe and cmd.level == ERROR and np.all(np.isfinite(cmd.u)) and "not finite" in cmd.message
    cmd = core.compute(50_000_000, np.array([np.inf] * 6), wp)
    assert cmd.safe and np.all(np.isfinite(cmd.u))
    # out-of-order stamp
    core.compute(100_000_000, x0, wp)
    cmd = core.compute(60_000_000, x0, wp)
    assert cmd.safe and cmd.level == WARN and "not after" in cmd.message
    # empty, one-pose and past paths
    one = Waypoints(wp.t_ns[:1], wp.x[:1], wp.y[:1], wp.yaw[:1])
    cmd = core.compute(150_000_000, x0, one)
    assert cmd.safe and cmd.level == ERROR and "at least 2" in cmd.message
    past = Waypoints(wp.t_ns[:10], wp.x[:10], wp.y[:10], wp.yaw[:10])
    cmd = core.compute(10**10, x0, past)
    assert cmd.safe and "past" in cmd.message
    cmd = core.compute(10**10 + 1, x0, None)
    assert cmd.safe and cmd.level == WARN
    # the safe command ramps acceleration toward the safe deceleration at the rate limit
    seq = [core.compute(10**10 + 2 + k, bad, wp).u[1] for k in range(60)]
    assert np.all(np.diff(seq) >= -cfg_daccel() - 1e-12) and seq[-1] == pytest.approx(-1.0)


def cfg_daccel():
    return thesis_preset("ramp").constraints.daccel_max


def test_unknown_formulation_and_bad_horizon_are_refused():
    from av_foundation.params import ParameterError
    with pytest.raises(ParameterError, match="not one of"):
        ControllerConfig(formulation="pid")
    with pytest.raises(ParameterError, match="control_horizon"):
        MPCSettings(horizon=5, control_horizon=10)
    with pytest.raises(ParameterError, match="ts"):
        MPCSettings(ts=0.0)


def test_lti_is_linearised_at_the_reference_start():
    core = ControllerCore(thesis_preset("u_shape", "lti"))
    ref = make_reference("u_shape")
    wp = sample_waypoints(ref, 0, 100, 50_000_000)
    core.compute(0, ref.initial_state(), wp)
    x_op, u_op = core.mpc.operating_point
    assert x_op[0] == pytest.approx(15.0) and x_op[2] == pytest.approx(0.0) and x_op[1] == x_op[3] == 0
    assert u_op[0] == 0.0 and u_op[1] == pytest.approx(0.02 * 9.81)
    assert isinstance(core.mpc, MPC)


def test_public_osqp_api_path_gives_identical_plans():
    """The direct call into OSQP's compiled solver and the documented Python API agree exactly."""
    ref = make_reference("parabola")
    cfg = thesis_preset("parabola", "lpv")
    wp = sample_waypoints(ref, 0, 200, cfg.mpc.ts_ns)
    fast, slow = ControllerCore(cfg), ControllerCore(cfg)
    slow.mpc._qp.ext = None
    slow.mpc._bind_fast()
    x = ref.initial_state()
    for k in range(20):
        a = fast.compute(k * cfg.mpc.ts_ns, x, wp)
        b = slow.compute(k * cfg.mpc.ts_ns, x, wp)
        assert np.array_equal(a.u, b.u) and np.array_equal(a.result.x_pred, b.result.x_pred)
        x = a.result.x_pred[1]
    act = a.result.active
    assert set(act) == {"ddelta", "daccel", "delta", "soft_vx", "soft_vy", "soft_accel"}
