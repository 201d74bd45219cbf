"""No input can crash, poison or stall the controller (core level, no ROS).

- a state outside the model's domain (Vx, Vy, yaw rate or position of 1e300) is refused with an
  ERROR before it reaches the MPC, and the steps after it are those of a run that never saw it
  after a short recovery (the safe command it was answered with decays), bit-identical to a run
  that saw a NaN state instead;
- a failed QP is answered by the shifted plan and resets the MPC (plan, scheduling, OSQP's duals
  and rho): the next step equals a fresh MPC's;
- quaternions: within the tolerance they are normalised, beyond it the state / path is refused;
- status classes (solved, inaccurate, budget, fallback, refused) are counted and carried by the
  Command and the sim's metrics.
"""
import dataclasses
import math

import numpy as np
import pytest

from av_foundation.msg_math import QUAT_NORM_TOL, measure_state, quat_to_yaw, yaw_to_quat
from av_foundation.params import Constraints, ParameterError, default_controller_config, thesis_preset
from lpv_mpc_av.sim import simulate
from lpv_mpc_controller import kernels
from lpv_mpc_controller.core import ERROR, OK, ControllerCore
from lpv_mpc_controller.mpc import MPC
from av_foundation.references import make_reference
from av_foundation.waypoints import Waypoints
from reference_publisher.sampling import sample_waypoints

K0 = 400      # steps of normal driving before the bad state
GOOD = 150    # good states after it


@pytest.fixture(scope="module")
def u_shape_states():
    """States of a closed-loop U-shape run (thesis setting) as the controller reads them."""
    cfg = thesis_preset("u_shape", "lpv")
    ref = make_reference("u_shape")
    sim = simulate(ref, cfg, duration=(K0 + GOOD + 2) * cfg.mpc.ts)
    wp = sample_waypoints(ref, 0, 4000, cfg.mpc.ts_ns)
    return cfg, wp, [measure_state(x) for x in sim.states]


def replay(cfg, wp, states, bad=None):
    """Feed states[0..K0) and states[K0+1..K0+GOOD] to a fresh core, with ``bad`` at step K0.
    Returns (the bad state's Command or None, the good commands after it)."""
    core = ControllerCore(cfg)
    ts = cfg.mpc.ts_ns
    for k in range(K0):
        core.compute(k * ts, states[k], wp)
    first = core.compute(K0 * ts, bad, wp) if bad is not None else None
    after = [core.compute((K0 + j) * ts, states[K0 + j], wp) for j in range(1, GOOD + 1)]
    return first, after


@pytest.mark.parametrize("field,name", [(0, "Vx"), (1, "Vy"), (3, "yaw rate"), (4, "position"), (5, "position")])
def test_out_of_domain_state_is_refused_and_changes_nothing_later(u_shape_states, field, name):
    cfg, wp, states = u_shape_states
    bad = states[K0].copy()
    bad[field] = 1e300
    first, after = replay(cfg, wp, states, bad)
    assert first.level == ERROR and first.safe and first.result is None, first.message
    assert name in first.message and "domain" in first.message, first.message
    assert np.all(np.isfinite(first.u))
    assert first.counts["refused"] == 1
    # every good step afterwards is an OK, converged QP (no max-iterations chain, no fallback)
    assert all(c.level == OK and c.status_class in ("solved", "inaccurate") for c in after), \
        [c.message for c in after if c.level != OK][:3]
    # equal to a run that got a NaN state there (the same refusal path) ...
    nan = states[K0].copy()
    nan[2] = math.nan
    _, after_nan = replay(cfg, wp, states, nan)
    # (to rounding: two fresh cores can differ in the last bit, OSQP's vector code depends on
    # memory alignment; the project's closed-loop identity standard is 1e-9)
    d = [(j, a.u - b.u) for j, (a, b) in enumerate(zip(after, after_nan)) if np.max(np.abs(a.u - b.u)) > 1e-9]
    assert not d, d[:3]
    # ... and after a bounded recovery the same commands as a run that never saw it: the only
    # trace is the safe command's Delta-a step, which decays
    _, clean = replay(cfg, wp, states)
    diff = np.array([np.max(np.abs(a.u - b.u)) for a, b in zip(after, clean)])
    assert diff[0] <= cfg.constraints.daccel_max + 1e-9
    assert np.all(diff[30:] < 1e-6), diff[25:35]
    assert np.all(np.diff(diff[:20]) < 0)  # monotone recovery


def test_refused_state_messages_and_bounds_are_parameters():
    cfg = thesis_preset("ramp", "lpv")
    cfg = cfg.replace(constraints=dataclasses.replace(cfg.constraints, domain_vx_max=40.0, domain_vy_max=2.0,
                                                      domain_yaw_rate_max=1.0, domain_position_max=1e4))
    core = ControllerCore(cfg)
    wp = sample_waypoints(make_reference("ramp"), 0, 400, cfg.mpc.ts_ns)
    x0 = make_reference("ramp").initial_state()
    assert core.compute(0, x0, wp).level == OK
    for i, v, word in ((0, 41.0, "domain_vx_max"), (1, -2.5, "domain_vy_max"), (3, 1.5, "domain_yaw_rate_max"),
                       (5, 2e4, "domain_position_max"), (0, 0.3, "Vx >= 0.50")):
        x = x0.copy()
        x[i] = v
        cmd = core.compute(50_000_000, x, wp)
        assert cmd.level == ERROR and cmd.safe and word in cmd.message, cmd.message
    with pytest.raises(ParameterError, match="domain_vx_max"):
        Constraints(domain_vx_max=0.5)
    with pytest.raises(ParameterError, match="domain_yaw_rate_max"):
        Constraints(domain_yaw_rate_max=-1.0)


def test_reference_outside_the_domain_is_refused():
    cfg = thesis_preset("ramp", "lpv")
    core = ControllerCore(cfg)
    x0 = make_reference("ramp").initial_state()
    t = np.arange(40, dtype=np.int64) * cfg.mpc.ts_ns
    fast = Waypoints(t_ns=t, x=5000.0 * np.arange(40), y=np.zeros(40), yaw=np.zeros(40))  # 100 km/s
    cmd = core.compute(0, x0, fast)
    assert cmd.level == ERROR and cmd.safe and "asks for" in cmd.message, cmd.message
    huge = Waypoints(t_ns=t, x=1e300 * np.ones(40), y=np.zeros(40), yaw=np.zeros(40))
    cmd = core.compute(0, x0, huge)
    assert cmd.level == ERROR and "domain_position_max" in cmd.message, cmd.message


MPC_CASES = [(f, c) for f in ("lpv", "ltv", "nmpc") for c in ((True, False) if kernels.AVAILABLE else (False,))]


@pytest.mark.parametrize("formulation,compiled", MPC_CASES)
def test_failed_qp_resets_the_mpc_to_a_fresh_one(formulation, compiled):
    """A QP that fails (NaN data) is answered by the shifted plan; the step after it is
    bit-identical to a fresh MPC's first step (warm start, scheduling, OSQP duals and rho reset)."""
    cfg = thesis_preset("u_shape", formulation)
    x = np.array([15.0, 0.1, 0.05, 0.01, 1.0, 250.3])
    ref = np.tile(x, (cfg.mpc.horizon, 1))
    ref[:, 4] = 0.75 * np.arange(cfg.mpc.horizon)
    ref[:, 5] = 250.0
    m, fresh = MPC(cfg, compiled=compiled), MPC(cfg, compiled=compiled)
    for _ in range(5):
        m.step(x, np.array([0.0, 0.2]), ref)
    bad = ref.copy()
    bad[3, 4] = math.nan
    r = m.step(x, np.array([0.0, 0.2]), bad)
    assert r.status_class == "fallback" and not r.solved and np.all(np.isfinite(r.u))
    assert abs(r.u[0]) <= cfg.constraints.delta_max and m.qp_failures == 1 and m.counts["fallback"] == 1
    a = m.step(x, np.array([0.001, 0.25]), ref)
    b = fresh.step(x, np.array([0.001, 0.25]), ref)
    assert a.status_class == "solved"
    assert np.array_equal(a.u_plan, b.u_plan) and a.qp_iterations == b.qp_iterations


def test_quaternions_are_normalised_within_the_tolerance_and_refused_beyond():
    qz, qw = yaw_to_quat(math.pi / 2)
    assert quat_to_yaw(0.0, 0.0, qz, qw) == pytest.approx(math.pi / 2, abs=1e-15)
    # scaled within the tolerance: normalised, the right yaw
    s = 1.0 + 0.5 * QUAT_NORM_TOL
    assert quat_to_yaw(0.0, 0.0, s * qz, s * qw) == pytest.approx(math.pi / 2, abs=1e-12)
    # scaled beyond it (read unnormalised, 1.2 x gives 134 deg), zero, non-finite: NaN
    for q in ((0.0, 0.0, 1.2 * qz, 1.2 * qw), (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, math.inf, 1.0),
              (0.0, 0.0, 0.5 * qz, 0.5 * qw)):
        assert math.isnan(quat_to_yaw(*q)), q
    # a unit quaternion is read exactly as before (bit-identical closed loops)
    rng = np.random.default_rng(1)
    for yaw in rng.uniform(-4, 4, 200):
        qz, qw = yaw_to_quat(yaw)
        assert quat_to_yaw(0.0, 0.0, qz, qw) == math.atan2(2.0 * qw * qz, 1.0 - 2.0 * qz * qz)
    # the core refuses the resulting NaN heading with a message that says why
    cfg = thesis_preset("ramp", "lpv")
    core = ControllerCore(cfg)
    wp = sample_waypoints(make_reference("ramp"), 0, 400, cfg.mpc.ts_ns)
    x = make_reference("ramp").initial_state()
    x[2] = quat_to_yaw(0.0, 0.0, 0.0, 0.0)
    cmd = core.compute(0, x, wp)
    assert cmd.level == ERROR and "not finite" in cmd.message and "quaternion" in cmd.message


def test_path_with_a_bad_quaternion_is_refused():
    cfg = thesis_preset("ramp", "lpv")
    core = ControllerCore(cfg)
    t = np.arange(40, dtype=np.int64) * cfg.mpc.ts_ns
    wp = Waypoints(t_ns=t, x=10.0 * t / 1e9, y=np.zeros(40), yaw=np.zeros(40),
                   problem="pose 3: orientation (0, 0, 0, 0) is not a unit quaternion")
    cmd = core.compute(0, np.array([10.0, 0, 0, 0, 0, 0]), wp)
    assert cmd.level == ERROR and "pose 3" in cmd.message and "quaternion" in cmd.message
    assert "pose 3" in wp.window(0, 10).problem  # a window keeps the problem


def test_status_classes_are_counted_in_commands_and_sim_metrics():
    cfg = default_controller_config()
    r = simulate(make_reference("lane_change"), cfg, duration=4.0)
    m = r.metrics
    keys = ("qp_solved", "qp_inaccurate", "qp_budget", "qp_fallback", "refused")
    assert sum(m[k] for k in keys) == m["steps"]
    assert m["qp_failures"] == m["qp_fallback"] + m["refused"]
    core = ControllerCore(cfg)
    wp = sample_waypoints(make_reference("lane_change"), 0, 400, cfg.mpc.ts_ns)
    x0 = make_reference("lane_change").initial_state()
    c1 = core.compute(0, x0, wp)
    bad = x0.copy()
    bad[0] = math.nan
    c2 = core.compute(50_000_000, bad, wp)
    assert c1.status_class in ("solved", "inaccurate") and c2.status_class == "refused"
    assert c2.counts["refused"] == 1 and c2.counts[c1.status_class] == 1


@pytest.mark.parametrize("formulation", ["lpv", "nmpc"])
def test_time_budget_is_enforced_inside_osqp_in_real_time_mode(formulation):
    """A budget far below what the QP needs: OSQP stops at its time limit, the step uses the
    best iterate (class 'budget', within the hard limits, finite); without realtime the same
    setting does not act (deterministic offline runs)."""
    cfg = default_controller_config().replace(formulation=formulation)
    cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, time_budget=1e-4, eps_abs=1e-9, eps_rel=1e-9))
    x = np.array([15.0, 0.0, 0.5, 0.0, 0.0, 20.0])  # 20 m off, 30 deg heading error
    ref = np.zeros((cfg.mpc.horizon, 6))
    ref[:, 0] = 15.0
    ref[:, 4] = 0.75 * np.arange(1, cfg.mpc.horizon + 1)
    rt, off = MPC(cfg, realtime=True), MPC(cfg)
    assert rt.budget_s == pytest.approx(5e-6) and off.budget_s == 0.0
    assert rt._qp.ext.get_settings().time_limit == pytest.approx(4.5e-6)
    r = rt.step(x, np.array([0.0, 0.2]), ref)
    assert r.status_class == "budget" and "time limit" in r.status, r.status
    assert np.all(np.isfinite(r.u)) and abs(r.u[0]) <= cfg.constraints.ddelta_max + 1e-12
    assert abs(r.u[1] - 0.2) <= cfg.constraints.daccel_max + 1e-12
    assert rt.counts["budget"] == 1 and rt.qp_failures == 0
    r2 = off.step(x, np.array([0.0, 0.2]), ref)
    assert "time limit" not in r2.status


def test_new_parameters_are_declared_ros_parameters_with_ranges():
    """domain_* and time_budget come from the RANGES dicts, so the node declares them with their
    ranges (ros_params.controller_specs) and the shipped YAML carries them."""
    from av_foundation.ros import params as RP
    from av_foundation.params import config_path, load_ros_params
    specs = {s.name: s for s in RP.controller_specs()}
    shipped = load_ros_params(config_path("controller.yaml"), "controller")
    for name, (lo, hi) in {"domain_vx_max": (0.2, 1000.0), "domain_vy_max": (0.01, 1000.0),
                           "domain_yaw_rate_max": (0.01, 100.0), "domain_position_max": (1.0, 1e9),
                           "time_budget": (0.0, 100.0)}.items():
        s = specs[name]
        assert (s.lo, s.hi) == (lo, hi) and s.read_only and s.kind == "double", s
        assert name in shipped
    assert default_controller_config().mpc.max_iter == 1500
