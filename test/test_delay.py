"""Actuation-delay compensation (lpv_mpc_controller/delay.py): the prediction over the delay
matches a plant that applies the commands late, and the compensated closed loop tracks a delayed
plant as well as the undelayed loop tracks the undelayed plant."""
import collections
import dataclasses

import numpy as np
import pytest

from av_plant_sim.vehicle import Plant
from lpv_mpc_av import metrics as M
from av_foundation import params as P
from av_foundation.msg_math import measure_state
from lpv_mpc_av.sim import reference_waypoints
from lpv_mpc_controller.core import ControllerCore
from lpv_mpc_controller.delay import DelayCompensator
from av_foundation.references import make_reference

TS_NS = 50_000_000


def test_applied_input_is_the_command_sent_one_delay_earlier():
    d = DelayCompensator(0.1, P.VehicleParams(), (0.0, 0.2))
    assert d.applied(0) == (0.0, 0.2)            # nothing sent yet: the initial input
    for k in range(5):
        d.record(k * TS_NS, (0.01 * k, 0.1 * k))
    # at t = 0.25 s the actuator applies what was sent at 0.15 s (queries at or after the last send)
    assert d.applied(5 * TS_NS) == pytest.approx((0.03, 0.3))
    assert d.applied(5 * TS_NS - 1) == pytest.approx((0.02, 0.2))
    segs = d.schedule(5 * TS_NS)
    assert [(a, b) for a, b, _ in segs] == [(5 * TS_NS, 6 * TS_NS), (6 * TS_NS, 7 * TS_NS)]
    assert [u for _, _, u in segs] == [pytest.approx((0.03, 0.3)), pytest.approx((0.04, 0.4))]
    d.record(5 * TS_NS, (0.05, 0.5))
    d.record(5 * TS_NS, (9.0, 9.0))               # a re-sent stamp replaces its command
    assert d.applied(7 * TS_NS) == (9.0, 9.0)


def test_prediction_equals_the_state_of_a_plant_that_applies_commands_late():
    vp = P.VehicleParams()
    delay_steps = 3
    d = DelayCompensator(delay_steps * TS_NS / 1e9, vp, (0.0, vp.mu * vp.g))
    plant = Plant(vp, [15.0, 0.0, 0.2, 0.0, 10.0, -3.0], substeps=4)
    fifo = collections.deque([(0.0, vp.mu * vp.g)] * delay_steps)
    rng = np.random.default_rng(3)
    states, preds = [], {}
    for k in range(40):
        t = k * TS_NS
        preds[k + delay_steps] = d.predict(t, plant.state)
        u = (float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-1.0, 1.0)))
        d.record(t, u)
        fifo.append(u)
        states.append(plant.state)
        plant.step(fifo.popleft(), TS_NS / 1e9)
    states.append(plant.state)
    for k in range(delay_steps, 40):
        np.testing.assert_allclose(preds[k], states[k], rtol=0, atol=1e-7)


def test_zero_delay_changes_nothing():
    d = DelayCompensator(0.0, P.VehicleParams(), (0.0, 0.0))
    x = np.array([10.0, 0.1, 0.3, 0.01, 1.0, 2.0])
    np.testing.assert_array_equal(d.predict(0, x), x)
    assert ControllerCore(P.ControllerConfig()).delay.delay_ns == 0


def test_a_prediction_out_of_the_model_domain_falls_back_to_the_measurement():
    vp = P.VehicleParams()
    d = DelayCompensator(0.5, vp, (0.0, -20.0), vx_floor=0.5)   # hard braking from 2 m/s
    x = np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(d.predict(0, x), x)
    assert not d.last_ok


def test_bad_delay_refused():
    with pytest.raises(P.ParameterError):
        P.MPCSettings(actuation_delay=-0.1)
    with pytest.raises(P.ParameterError):
        P.MPCSettings(actuation_delay=float("nan"))


def _delayed_loop(scenario: str, plant_delay_s: float, compensate: bool) -> dict:
    """The closed loop of lpv_mpc_av.sim with a plant that applies each command plant_delay_s late."""
    ref = make_reference(scenario)
    # the shipped horizon with the thesis's ramp weights: the tight loop a 0.1 s delay breaks (the robust
    # default's slow steering tolerates it: 0.22 m uncompensated)
    cfg = P.default_controller_config().replace(weights=P.THESIS_WEIGHTS["ramp"])
    cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, actuation_delay=plant_delay_s if compensate else 0.0))
    ts_ns = cfg.mpc.ts_ns
    wp, steps = reference_waypoints(ref, ref.sim_time, ts_ns, cfg.mpc.horizon)
    plant = Plant(cfg.vehicle, ref.initial_state(), substeps=4)
    core = ControllerCore(cfg)
    fifo = collections.deque([core.u_prev.copy()] * int(round(plant_delay_s * 1e9 / ts_ns)))
    xs, us = [plant.state], []
    for k in range(steps):
        fifo.append(core.compute(k * ts_ns, measure_state(plant.x), wp).u.copy())
        us.append(fifo.popleft())
        xs.append(plant.step(us[-1], ts_ns / 1e9))
    xs = np.array(xs)
    return M.evaluate(np.arange(len(xs)) * ts_ns / 1e9, xs, np.array(us), ref, cfg.constraints, cfg.vehicle)


def test_compensation_tracks_a_delayed_plant_as_well_as_no_delay():
    """Lane change (ISO-style double lane change, 15 m/s), shipped horizon, thesis ramp weights, plant 0.1 s late:
    uncompensated 1.18 m cross-track max; compensated 0.0975 m, the undelayed loop's figure."""
    nominal = _delayed_loop("lane_change", 0.0, False)["cross_track_max_m"]
    late = _delayed_loop("lane_change", 0.1, False)["cross_track_max_m"]
    compensated = _delayed_loop("lane_change", 0.1, True)["cross_track_max_m"]
    assert compensated <= nominal * 1.05 + 1e-3
    assert late > 5 * compensated


def _slow_odometry_loop(scenario: str, every: int, predict: bool) -> dict:
    """The closed loop with odometry every ``every`` control periods: at the ticks between, the
    controller has only the last (older) state. ``predict``: it predicts that state to the tick
    (the real-time node's behaviour); otherwise the last command is held (what the node did before)."""
    ref = make_reference(scenario)
    # the shipped horizon with the thesis's ramp weights (r_delta 0.297, not the shipped 1000): the
    # tighter loop, in which a command held over a missing state shows
    cfg = P.default_controller_config().replace(weights=P.THESIS_WEIGHTS["ramp"])
    ts_ns = cfg.mpc.ts_ns
    wp, steps = reference_waypoints(ref, ref.sim_time, ts_ns, cfg.mpc.horizon)
    plant = Plant(cfg.vehicle, ref.initial_state(), substeps=4)
    core = ControllerCore(cfg)
    xs, us = [plant.state], []
    odo = (0, measure_state(plant.x))
    u = core.u_prev.copy()
    for k in range(steps):
        if k % every == 0:
            odo = (k * ts_ns, measure_state(plant.x))
        if k % every == 0 or predict:
            u = core.compute(odo[0], odo[1], wp, now_ns=k * ts_ns).u.copy()
        us.append(u)
        xs.append(plant.step(u, ts_ns / 1e9))
        if abs(xs[-1][5] - ref.sample([(k + 1) * ts_ns / 1e9]).y[0]) > 50:
            break
    xs = np.array(xs)
    return M.evaluate(np.arange(len(xs)) * ts_ns / 1e9, xs, np.array(us), ref, cfg.constraints, cfg.vehicle)


def test_odometry_at_half_the_control_rate_is_predicted_to_the_tick():
    """U-shape, shipped horizon, thesis ramp weights: odometry every second period. Holding the command between
    states loses the U-turn; predicting the older state to the tick with the commands sent
    tracks about as the full-rate loop does (0.0102 m)."""
    nominal = _slow_odometry_loop("u_shape", 1, True)["cross_track_max_m"]
    predicted = _slow_odometry_loop("u_shape", 2, True)["cross_track_max_m"]
    held = _slow_odometry_loop("u_shape", 2, False)["cross_track_max_m"]
    assert predicted < 3 * nominal + 0.02
    assert held > 10 * predicted


def test_a_state_reused_at_a_later_tick_is_answered_not_refused():
    cfg = P.thesis_preset("ramp")
    core = ControllerCore(cfg)
    ref = make_reference("ramp")
    wp, _ = reference_waypoints(ref, 5.0, cfg.mpc.ts_ns, cfg.mpc.horizon)
    x0 = ref.initial_state()
    assert core.compute(0, x0, wp).level == 0
    again = core.compute(0, x0, wp, now_ns=cfg.mpc.ts_ns)  # the same state, one tick later
    assert again.level == 0 and not again.safe
    stale = core.compute(0, x0, wp, now_ns=cfg.mpc.ts_ns)  # same state, same tick: a repeat
    assert stale.safe


def test_previous_plan_is_aligned_by_elapsed_time():
    """A step three periods after the previous one shifts the previous plan by three periods (two
    in MPC.advance, one in the step); one period later changes nothing (lock-step, offline)."""
    from lpv_mpc_controller.mpc import MPC
    cfg = P.thesis_preset("u_shape")
    ref = make_reference("u_shape")
    wp, _ = reference_waypoints(ref, 10.0, cfg.mpc.ts_ns, cfg.mpc.horizon)
    core = ControllerCore(cfg)
    core.compute(0, ref.initial_state(), wp)
    x_before, du_before = core.mpc.prev_x_pred.copy(), core.mpc.prev_du.copy()
    calls = []
    advance = core.mpc.advance
    core.mpc.advance = lambda n: (calls.append(n), advance(n))
    core.compute(3 * TS_NS, ref.initial_state() + np.array([0, 0, 0, 0, 45 * 0.05, 0]), wp)
    assert calls == [3]
    m = MPC(cfg)
    m.prev_x_pred, m.prev_u_plan, m.prev_du = x_before.copy(), np.zeros((cfg.mpc.horizon, 2)), du_before.copy()
    m.advance(3)
    np.testing.assert_array_equal(m.prev_x_pred[:-2], x_before[2:])
    np.testing.assert_array_equal(m.prev_x_pred[-2:], np.repeat(x_before[-1:], 2, axis=0))
    np.testing.assert_array_equal(m.prev_du[:-2], du_before[2:])
    assert np.all(m.prev_du[-2:] == 0.0)
    m.advance(1)  # the usual case: nothing
    np.testing.assert_array_equal(m.prev_x_pred[:-2], x_before[2:])
    m.advance(cfg.mpc.control_horizon + 1)  # a gap longer than the plan: nothing of it is kept
    assert m.prev_x_pred is None
