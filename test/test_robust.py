"""Robustness in the controller (docs/robust.md): the steering servo in the prediction
(``servo_tau``) and offset-free tracking (``disturbance_gain``). Mechanisms, not timings."""
import dataclasses

import numpy as np
import pytest

from av_plant_sim.plants import make_plant
from av_foundation import params as P
from lpv_mpc_av.sim import simulate
from lpv_mpc_controller.core import ControllerCore
from lpv_mpc_controller.delay import DelayCompensator
from lpv_mpc_controller.mpc import MPC
from av_foundation.references import Reference, ReferenceSample

TS_NS = 50_000_000


def servo_plant(tau, delay=0.0, vehicle=None, x0=(15.0, 0.0, 0.1, 0.0, 5.0, -2.0)):
    cfg = P.plant_config("linear").replace(servo_tau=tau, delay=delay)
    return make_plant(cfg, vehicle or P.VehicleParams(), np.array(x0), substeps=8)


def test_servo_estimate_and_prediction_equal_a_servo_plant_behind_a_delay():
    """The compensator's open-loop servo angle and its prediction over the delay equal a plant with
    that delay and servo (same model), whatever the commands."""
    vp = P.VehicleParams()
    tau, delay_steps = 0.08, 2
    u0 = (0.0, vp.mu * vp.g)
    d = DelayCompensator(delay_steps * TS_NS / 1e9, vp, u0, servo_tau=tau)
    plant = servo_plant(tau, delay_steps * TS_NS / 1e9)
    rng = np.random.default_rng(5)
    preds, states, angles = {}, [], []
    for k in range(40):
        t = k * TS_NS
        u = (float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-1.0, 1.0))) if k else u0
        preds[k + delay_steps] = (d.predict(t, plant.state), d.servo_at(t + delay_steps * TS_NS))
        d.record(t, u)
        states.append(plant.state)
        angles.append(plant.inner.steering if hasattr(plant, "inner") else plant.steering)
        plant.step(u, TS_NS / 1e9)
    for k in range(delay_steps, 40):
        x_pred, s_pred = preds[k]
        np.testing.assert_allclose(x_pred, states[k], rtol=0, atol=1e-6)
        assert s_pred == pytest.approx(angles[k], abs=1e-7)  # (the plant: RK4 of the servo)
    # a state stamped before the last command: the servo angle is recovered from the history
    assert d.servo_at(30 * TS_NS) == pytest.approx(angles[30], abs=1e-7)


def _prediction(mpc, x0, u_prev, s0, traj, u_plan, du):
    """The MPC's condensed prediction xf + G du for the command increments du, scheduled on the
    trajectory traj (as if the previous step had predicted it)."""
    N = mpc.N
    mpc.prev_x_pred = np.vstack([x0, traj[:N]])
    mpc.prev_u_plan = np.vstack([u_plan[:1], u_plan[:N - 1]])
    mpc.ws.servo[0] = s0 if mpc._servo_on else 0.0
    mpc._lpv_model(x0, u_prev, heading=True)
    xf, G = mpc._condense(x0, u_prev)
    return xf[1:] + (G.reshape(6 * N, -1) @ du.ravel()).reshape(N, 6)


@pytest.mark.parametrize("compiled", [False, True])
def test_prediction_with_the_servo_matches_a_servo_plant_over_the_horizon(compiled):
    """For a given steering plan, the prediction with servo_tau equal to the plant's servo follows the
    servo plant to the Euler discretisation's accuracy (as the servo-free prediction follows the servo-free
    plant); the servo-free prediction of the servo plant is far off."""
    from lpv_mpc_controller import kernels
    if compiled and not kernels.AVAILABLE:
        pytest.skip("numba not installed")
    tau = 0.15
    cfg = P.default_controller_config()
    N, Nc = cfg.mpc.horizon, cfg.mpc.control_horizon
    vp = cfg.vehicle
    x0 = np.array([15.0, 0.0, 0.1, 0.0, 5.0, -2.0])
    u_prev = np.array([0.0, vp.mu * vp.g])
    s0 = -0.02  # the servo still lags behind an earlier command
    du = np.zeros((Nc, 2))
    du[:6, 0] = 0.006
    du[6:12, 0] = -0.008
    u_plan = u_prev + np.cumsum(du, axis=0)[np.minimum(np.arange(N), Nc - 1)]

    def plant_run(t):
        pl = servo_plant(t, x0=x0) if t > 0 else servo_plant(0.0, x0=x0)
        if t > 0:
            pl.z[6] = s0
        out = []
        for i in range(N):
            out.append(pl.step(u_plan[i], cfg.mpc.ts))
        return np.array(out)

    with_servo, without = plant_run(tau), plant_run(0.0)
    m_servo = MPC(cfg.replace(mpc=dataclasses.replace(cfg.mpc, servo_tau=tau)), compiled=compiled)
    m_plain = MPC(cfg, compiled=compiled)
    err = {}
    for name, m, plant_traj in (("servo", m_servo, with_servo), ("plain on servo plant", m_plain, with_servo),
                                ("plain", m_plain, without)):
        pred = _prediction(m, x0, u_prev, s0, plant_traj, u_plan, du)
        err[name] = float(np.max(np.hypot(pred[:, 4] - plant_traj[:, 4], pred[:, 5] - plant_traj[:, 5])))
    assert err["plain on servo plant"] > 0.05, err                 # the servo matters over 1.5 s
    assert err["servo"] < 0.1 * err["plain on servo plant"], err
    assert err["servo"] < 2.0 * err["plain"] + 0.01, err           # as good as the model without servo


def test_applied_plan_is_the_servo_mean_over_each_step():
    """applied_plan: the exact mean of the first-order servo's angle over each step."""
    cfg = P.default_controller_config()
    tau, ts = 0.1, cfg.mpc.ts
    m = MPC(cfg.replace(mpc=dataclasses.replace(cfg.mpc, servo_tau=tau)), compiled=False)
    cmds = np.zeros((cfg.mpc.horizon, 2))
    cmds[:, 0] = 0.05
    ua = m.applied_plan(cmds, 0.0)
    t = ts * np.arange(cfg.mpc.horizon)
    # mean of 0.05 (1 - exp(-s/tau)) over [t, t + ts]
    exact = 0.05 * (1.0 - tau / ts * (np.exp(-t / tau) - np.exp(-(t + ts) / tau)))
    np.testing.assert_allclose(ua[:, 0], exact, rtol=0, atol=1e-15)
    assert m.applied_plan(cmds, 0.0) is not cmds
    assert MPC(cfg, compiled=False).applied_plan(cmds, 0.0) is cmds  # servo off: the commands


@pytest.mark.parametrize("mismatch", ["rolling_resistance", "rolling_resistance_delay_servo", "yaw_moment",
                                      "yaw_moment_shipped_weights"])
def test_a_steady_mismatch_gives_no_steady_error_with_the_disturbance_estimate(mismatch):
    """On a steady straight at 15 m/s: a plant with 5x the model's rolling resistance (mu 0.1 against
    0.02) leaves a clear steady along-track error without the estimator, none with it; so does a
    constant yaw moment (1 rad/s^2 of yaw acceleration: road camber, a pulling brake) across the track.
    With a 0.1 s actuation delay and a 0.05 s servo (plant and controller) the estimate works through
    the delay compensation. With the thesis's ramp weights, and for the yaw moment also with the
    shipped (robust) weights, whose Vy weight (7.3 against 0.065) would hold the sideslip the car
    needs against the moment if the reference kept Vy = 0 (0.077 m of 0.256 m before the Vy
    reference followed the estimate: ControllerCore._disturbed_vy_reference)."""
    cfg = P.default_controller_config()
    if not mismatch.endswith("shipped_weights"):
        cfg = cfg.replace(weights=P.THESIS_WEIGHTS["ramp"])
    ref = Straight()
    err = {}
    for g in (0.0, 0.5):
        c = cfg.replace(mpc=dataclasses.replace(cfg.mpc, disturbance_gain=g))
        if mismatch.startswith("rolling_resistance"):
            plant = None
            if mismatch.endswith("delay_servo"):
                c = c.replace(mpc=dataclasses.replace(c.mpc, actuation_delay=0.1, servo_tau=0.05))
                plant = P.plant_config("linear").replace(delay=0.1, servo_tau=0.05)
            r = simulate(ref, c, plant_vehicle=dataclasses.replace(cfg.vehicle, mu=0.1), plant=plant)
            xs, t = r.states[1:], r.t[1:]
        else:
            from lpv_mpc_av.sim import simulate_disturbed
            xs = simulate_disturbed(ref, c, (0.0, 0.0, 1.0))[1:]
            t = cfg.mpc.ts * np.arange(1, len(xs) + 1)
        last = slice(-100, None)  # the last 5 s
        err[g] = float(np.max(np.hypot(xs[last, 4] - ref.speed * t[last], xs[last, 5])))
    assert err[0.0] > 0.05, err
    assert err[0.5] < 0.05 * err[0.0], err


class Straight(Reference):
    """Constant speed along the X axis."""
    name = "straight"
    speed = 15.0
    t_end = 60.0
    sim_time = 20.0

    def _sample_inside(self, t):
        n = t.shape[0]
        return ReferenceSample(t, self.speed * t, np.zeros(n), np.zeros(n), np.full(n, self.speed), np.zeros(n))


def test_disturbance_estimate_resets_on_a_safe_command_and_skips_gaps():
    cfg = P.default_controller_config()
    cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, disturbance_gain=1.0))
    ref = Straight()
    from lpv_mpc_av.sim import reference_waypoints
    wp, _ = reference_waypoints(ref, 5.0, cfg.mpc.ts_ns, cfg.mpc.horizon)
    core = ControllerCore(cfg)
    x = ref.initial_state()
    core.compute(0, x, wp)
    x2 = np.asarray(core.mpc.prev_x_pred[1]).copy()
    x2[3] += 0.01  # the yaw rate came out 0.01 rad/s higher than predicted: 0.2 rad/s^2 over 0.05 s
    x2[1] += 0.01  # (Vy' is not estimated)
    core.compute(TS_NS, x2, wp)
    assert core.disturbance[2] == pytest.approx(0.2, rel=0.05)
    assert abs(core.disturbance[0]) < 1e-2 and core.disturbance[1] == 0.0
    assert core.mpc.ws.dist[3] == pytest.approx(0.05 * core.disturbance[2])
    before = core.disturbance.copy()
    # a state after a gap of 10 periods: no update (the elapsed time is too long to attribute)
    core.compute(11 * TS_NS, np.asarray(core.mpc.prev_x_pred[1]) + [0, 0, 0, 0.05, 0, 0], wp)
    np.testing.assert_array_equal(core.disturbance, before)
    cmd = core.compute(12 * TS_NS, [float("nan")] * 6, wp)
    assert cmd.safe
    np.testing.assert_array_equal(core.disturbance, 0.0)
    assert not core.mpc.ws.dist.any()


def test_identified_servo_and_delay_are_written_as_the_controllers_own(tmp_path):
    """lpv-mpc identify's parameter file: the fitted delay as actuation_delay and the fitted servo as
    servo_tau (no longer folded into the delay), read back as the controller's settings."""
    from lpv_mpc_av.identify import Fit, write_params
    vp = P.VehicleParams()
    fit = Fit(vehicle=vp, servo_tau=0.043, delay=0.05, std_error=dict.fromkeys(
        ("cornering_front", "cornering_rear", "inertia_z", "servo_tau"), 0.0), residual_rms={}, cost=0.0, samples=1)
    path = write_params(fit, tmp_path / "v.yaml")
    cfg = P.controller_config_from_params(P.load_ros_params(path, "controller"))
    assert cfg.mpc.servo_tau == pytest.approx(0.043) and cfg.mpc.actuation_delay == pytest.approx(0.05)


def test_the_vy_reference_follows_the_yaw_disturbance_to_a_steady_state():
    """ControllerCore._disturbed_vy_reference: at the reference's Vx (straight, r = 0) the sideslip
    it asks, with the steering that cancels the net lateral force, balances the yaw disturbance:
    Vy' = 0 and psidot' = 0 in the model plus d (to the small-angle cos delta)."""
    from av_foundation import model
    cfg = P.default_controller_config().replace(mpc=dataclasses.replace(P.default_controller_config().mpc,
                                                                       disturbance_gain=0.5))
    core = ControllerCore(cfg)
    v = cfg.vehicle
    ref = np.zeros((5, 6))
    ref[:, 0] = np.linspace(10.0, 20.0, 5)
    for d_r in (1.0, -0.4):
        out = core._disturbed_vy_reference(ref, d_r)
        assert np.array_equal(out[:, [0, 2, 3, 4, 5]], ref[:, [0, 2, 3, 4, 5]]) and not np.shares_memory(out, ref)
        for vx, vy in out[:, :2]:
            fyr = -v.cornering_rear * vy / vx
            delta = -fyr / v.cornering_front + vy / vx       # Fyf = -Fyr: no net lateral force
            P_ = (v.mass, v.inertia_z, v.cornering_front, v.cornering_rear, v.lf, v.lr, 0.0)
            f = model.rhs(vx, vy, 0.0, 0.0, delta, 0.0, P_)
            tol = 2.0 * (1.0 - np.cos(delta)) * abs(d_r) + 1e-12  # the model has cos(delta) on Fyf
            assert abs(f[3] + d_r) < tol and abs(f[1]) < tol
    assert np.all(core._disturbed_vy_reference(ref, 0.0)[:, 1] == 0.0)
