"""Paths from other planners (av_foundation/path_plan.py, docs/paths.md), without ROS:

- untimed paths validate as their own kind; repeated points, one point, NaN, mixed stamps give
  clear errors (and the safe command in the controller);
- the planned speed profile respects every bound (hypothesis, random paths): v <= target,
  v^2 |kappa| <= a_lat, forward / backward acceleration within the limits, v >= vx_min, and it is
  the fastest such profile (every point is held by one of the bounds);
- the projection follows the branch it is on through a figure-eight's crossing;
- replanning: the path replaced every second by an offset, shifted, shorter/longer version: the
  command moves within the hard rate limits, the projection continues on the new path;
- a timed path whose stamps need more acceleration than the limits is detected and followed in
  space; the thesis scenarios' timed paths are not (their results stay bit-identical);
- closed loop: an untimed figure-eight (X, Y only), sparse (1 m) and dense + noisy (5 cm, 1 cm
  noise), tracked within 0.3 m cross-track at a curvature-limited speed; through `lpv-mpc sim`;
- odometry without Vy or yaw rate (kinematic odometry) is completed from the poses.
"""
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from path_shapes import lemniscate

from av_plant_sim.vehicle import Plant
from av_foundation import params as P
from lpv_mpc_av.metrics import cross_track
from av_foundation.msg_math import measure_state
from lpv_mpc_av.sim import reference_waypoints, simulate
from lpv_mpc_controller.core import ERROR, OK, WARN, ControllerCore
from av_foundation import path_plan as PF
from av_foundation.references import SplinePath, UntimedPath, make_reference
from av_foundation.waypoints import INFEASIBLE_TIMED, PATH_END, PLANNED, TIMED, UNTIMED, WaypointError, Waypoints, untimed_waypoints

CFG = P.default_controller_config()
TS_NS = CFG.mpc.ts_ns
# OSQP now and then stops at its iteration cap on these runs (0-1 steps of ~850; the step then
# applies the shifted previous plan): an MPC matter, not the path's; allowed up to 1 %
MAX_QP_FAILURES = 0.01


def fig8_cfg(speed=15.0, **kw):
    return CFG.replace(path=P.PathSettings(target_speed=speed, **kw))


# ---------------------------------------------------------------------------------- validation
def test_untimed_paths_are_their_own_kind_and_bad_ones_get_clear_errors():
    x = np.array([0.0, 1.0, 2.0, 3.0])
    wp = untimed_waypoints(x, 0 * x)
    assert wp.kind == UNTIMED and np.all(wp.t_ns == 0)
    same = Waypoints(t_ns=np.full(4, 7 * 10 ** 9, dtype=np.int64), x=x, y=0 * x, yaw=0 * x)
    assert same.kind == UNTIMED  # all stamps equal, not zero: untimed too
    timed = Waypoints(t_ns=np.arange(4, dtype=np.int64) * TS_NS, x=x, y=0 * x, yaw=0 * x)
    assert timed.kind == TIMED
    cases = [
        (untimed_waypoints([0.0, 1.0, 1.0, 2.0], [0.0, 0.0, 0.0, 0.0]), "repeated points: poses 1 and 2"),
        (untimed_waypoints([0.0], [0.0]), "at least 2 poses"),
        (untimed_waypoints([0.0, 1.0, math.nan], [0.0, 0.0, 0.0]), "non-finite"),
        (Waypoints(t_ns=np.array([0, 5, 5, 9], dtype=np.int64), x=x, y=0 * x, yaw=0 * x),
         "not strictly increasing .*untimed one all stamps equal"),
    ]
    for bad, reason in cases:
        with pytest.raises(WaypointError, match=reason):
            bad.validate()
        core = ControllerCore(CFG)
        cmd = core.compute(0, np.array([10.0, 0, 0, 0, 0, 0]), bad)
        assert cmd.safe and cmd.level == ERROR
        assert "rejected" in cmd.message
    with pytest.raises(WaypointError, match="same point"):
        PF.path_geometry([0.0, 1.0, 1.0], [0.0, 0.0, 0.0])


# ---------------------------------------------------------------------------------- speed profile
@st.composite
def random_paths(draw):
    """Random smooth-ish or jagged paths: a random walk of heading with random spacing, optional noise."""
    n = draw(st.integers(3, 120))
    spacing = draw(st.floats(0.05, 3.0))
    turn = draw(st.floats(0.0, 1.2))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    psi = np.cumsum(rng.uniform(-turn, turn, n - 1))
    seg = spacing * rng.uniform(0.3, 1.0, n - 1)
    x = np.concatenate([[0.0], np.cumsum(seg * np.cos(psi))])
    y = np.concatenate([[0.0], np.cumsum(seg * np.sin(psi))])
    return x, y


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=random_paths(), target=st.floats(0.2, 40.0), a_lat=st.floats(0.05, 10.0),
       smoothing=st.sampled_from([0.0, 0.5, 2.0, 5.0]), stop=st.booleans(),
       acc=st.floats(0.1, 5.0), dec=st.floats(0.1, 8.0), horizon=st.integers(5, 60))
def test_speed_profile_respects_every_bound(path, target, a_lat, smoothing, stop, acc, dec, horizon):
    x, y = path
    c = P.Constraints(accel_max=acc, accel_min=-dec)
    s_ = P.PathSettings(target_speed=target, lateral_accel_max=a_lat, path_smoothing=smoothing, stop_at_end=stop)
    plan = PF.plan_path(x, y, s_, c, ts=0.05, horizon=horizon)
    g, v = plan.geom, plan.v
    a_acc, a_dec = PF.planning_accels(c, 0.05, horizon)
    assert a_acc <= acc and a_dec <= dec
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(g.kappa)) and np.all(np.diff(g.s) > 0)
    tol = 1e-9
    v_cap = max(min(target, c.vx_max), c.vx_min)
    assert np.all(v <= v_cap * (1 + tol))
    assert np.all(v >= c.vx_min * (1 - tol))
    lat_ok = v ** 2 * np.abs(g.kappa) <= a_lat * (1 + 1e-7)
    assert np.all(lat_ok | (v <= c.vx_min * (1 + tol)))
    dv2 = np.diff(v ** 2) / (2 * np.diff(g.s))
    assert np.all(dv2 <= a_acc * (1 + 1e-7) + 1e-9)
    assert np.all(dv2 >= -a_dec * (1 + 1e-7) - 1e-9)
    if stop:
        assert c.vx_min * (1 - tol) <= v[-1] <= PF.STOP_SPEED * c.vx_min * (1 + tol)
    # the fastest such profile: every point is held by its own bound or by a neighbour's limit
    u = v ** 2
    lim = np.clip(np.minimum(target, np.sqrt(a_lat / np.maximum(np.abs(g.kappa), 1e-300))), c.vx_min, c.vx_max) ** 2
    if stop:
        lim[-1] = min(lim[-1], (PF.STOP_SPEED * c.vx_min) ** 2)
    ds = np.diff(g.s)
    held = np.isclose(u, lim, rtol=1e-7)
    held[1:] |= np.isclose(u[1:], u[:-1] + 2 * a_acc * ds, rtol=1e-7)
    held[:-1] |= np.isclose(u[:-1], u[1:] + 2 * a_dec * ds, rtol=1e-7)
    assert np.all(held)


def test_speed_profile_examples():
    s = np.linspace(0, 100, 1001)
    kappa = np.where((s >= 40) & (s <= 60), 0.05, 0.0)     # a 20 m bend of radius 20 m
    v = PF.speed_profile(s, kappa, 15.0, a_lat=2.0, a_acc=1.0, a_dec=2.0, v_min=1.0, v_max=30.0, v_end=1.0)
    assert v[(s > 41) & (s < 59)].max() == pytest.approx(math.sqrt(2.0 / 0.05))
    # braking into the bend at 2 m/s^2 from 15 m/s starts (15^2 - 40) / 4 = 46 m before it: from
    # the start (40 m before), so v(0)^2 = 40 + 4 * 40
    assert v[0] ** 2 == pytest.approx(40.0 + 2 * 2.0 * 40.0, rel=1e-3)
    i = np.searchsorted(s, 40.0)
    assert v[i] ** 2 == pytest.approx(40.0, rel=1e-3)
    assert v[-1] == 1.0
    # acceleration out of the bend at 1 m/s^2, then braking to vx_min at 2 m/s^2 over the last metres
    j = np.searchsorted(s, 70.0)
    assert v[j] ** 2 == pytest.approx(40.0 + 2 * 1.0 * 10.0, rel=1e-3)


def test_curvature_of_sparse_and_noisy_paths():
    """A circle of radius 25 m: 1 m points give the curvature within 1 %; 5 cm points with 1 cm
    noise within 30 % (rms 10 %) after the 2 m smoothing (unsmoothed: off by far more)."""
    for spacing, noise, tol in ((1.0, 0.0, 0.01), (0.05, 0.01, 0.30)):
        th = np.arange(0, 1.5 * np.pi, spacing / 25.0)
        rng = np.random.default_rng(1)
        x = 25 * np.cos(th) + noise * rng.standard_normal(th.shape)
        y = 25 * np.sin(th) + noise * rng.standard_normal(th.shape)
        g = PF.path_geometry(x, y, smoothing=2.0)
        inner = (g.s > 5) & (g.s < g.length - 5)
        err = np.abs(g.kappa[inner] * 25 - 1)
        print(f"circle R 25 m, {spacing} m points, {noise} m noise: curvature error max {err.max():.3f}, "
              f"rms {np.sqrt(np.mean(err ** 2)):.3f}")
        assert err.max() < tol and np.sqrt(np.mean(err ** 2)) < tol / 3
    raw = PF.path_geometry(x, y, smoothing=0.0)
    assert np.max(np.abs(raw.kappa[inner] * 25 - 1)) > 1.0


# ---------------------------------------------------------------------------------- projection
def test_projection_follows_its_branch_through_the_figure_eight_crossing():
    x, y, _ = lemniscate(a=60.0, spacing=1.0)
    plan = PF.plan_path(x, y, P.PathSettings(), P.Constraints())
    g = plan.geom
    L = plan.length
    # the vehicle moves along the path (0.7 m per step, 0.2 m to the left of it), heading along it
    s_true = np.arange(0.0, L, 0.7)
    xs, ys, psis, _, _ = plan.at(s_true)
    xs = xs - 0.2 * np.sin(psis)
    ys = ys + 0.2 * np.cos(psis)
    s_prev = None
    got = []
    for px, py, ps in zip(xs, ys, psis):
        s_prev = plan.project(px, py, ps, s_prev, 5.0)
        got.append(s_prev)
    got = np.array(got)
    assert np.max(np.abs(got - s_true)) < 0.05
    # the crossing is passed in the middle of the lap: the other branch is as near as this one
    mid = np.argmin(np.abs(s_true - L / 2))
    assert math.hypot(xs[mid], ys[mid]) < 1.0
    # without a previous projection the heading decides at the crossing
    for s0 in (0.0, L / 2):
        px, py, ps, _, _ = plan.at(np.array([s0]))
        assert plan.project(px[0], py[0], ps[0], None, 5.0) == pytest.approx(s0, abs=0.1)
    # a distance-only nearest point would jump branches there: the windowed search does not
    jumped = plan.project(0.0, 0.0, float(g.psi[0]), L / 2 - 1.0, 5.0)
    assert jumped == pytest.approx(L / 2, abs=1.5)


# ---------------------------------------------------------------------------------- closed loops
def closed_loop(cfg, path_for_step, x0, steps, measure=None, every=1):
    """ControllerCore + Plant with the path given per step; returns states, inputs, commands."""
    core = ControllerCore(cfg)
    plant = Plant(cfg.vehicle, x0, substeps=4)
    states, inputs, cmds = [np.array(plant.x)], [], []
    u = None
    for k in range(steps):
        if k % every == 0:
            m = measure_state(plant.x)
            if measure is not None:
                m = measure(m)
            cmd = core.compute(k * TS_NS, m, path_for_step(k, core))
            cmds.append(cmd)
            u = cmd.u
        inputs.append(np.array(u))
        plant.step(u, TS_NS / 1e9)
        states.append(np.array(plant.x))
    return core, np.array(states), np.array(inputs), cmds


def test_replanning_every_second_keeps_the_command_within_the_rate_limits():
    """A planner re-sends the figure-eight every second, offset sideways by a random 0-5 cm
    (either side), starting at the vehicle (the part behind it dropped) and with a different
    length each time."""
    x, y, dense = lemniscate(a=60.0, spacing=1.0)
    base = UntimedPath(x, y, target_speed=12.0)
    cfg = fig8_cfg(12.0)
    seg = np.hypot(np.diff(x), np.diff(y))
    s_raw = np.concatenate([[0.0], np.cumsum(seg)])
    nx, ny = np.gradient(y), -np.gradient(x)
    nrm = np.hypot(nx, ny)
    nx, ny = nx / nrm, ny / nrm
    state = {"wp": None, "paths": 0, "offset": 0.0, "start": 0.0}
    replan_steps = []

    def path_for_step(k, core):
        if k % 20 == 0:
            # start 3 m behind the vehicle's arc length on the previous path, end 60-220 m ahead
            # (the projection's arc length is the current path's, which starts at state["start"])
            s_here = 0.0 if core.paths.s is None else state["start"] + core.paths.s
            rng = np.random.default_rng(k)
            off = rng.uniform(-0.05, 0.05)
            keep = (s_raw >= s_here - 3.0) & (s_raw <= s_here + rng.uniform(60.0, 220.0))
            state["start"] = float(s_raw[keep][0])
            state["wp"] = untimed_waypoints(x[keep] + off * nx[keep], y[keep] + off * ny[keep])
            state["paths"] += 1
            state["offset"] = off
            replan_steps.append(k)
        return state["wp"]

    steps = 600
    core, states, inputs, cmds = closed_loop(cfg, path_for_step, base.planned(cfg).initial_state(), steps)
    c = cfg.constraints
    du = np.abs(np.diff(inputs, axis=0))
    print(f"replanning: {state['paths']} paths, max |d delta| {du[:, 0].max():.5f} (limit {c.ddelta_max:.5f}), "
          f"max |d a| {du[:, 1].max():.4f} (limit {c.daccel_max})")
    assert core.paths.replans == state["paths"] == steps // 20
    # hard limits in the QP: they hold to OSQP's tolerance (eps_abs 1e-4 on scaled increments)
    assert np.all(du[:, 0] <= c.ddelta_max * (1 + 1e-4)) and np.all(du[:, 1] <= c.daccel_max * (1 + 1e-4))
    sat = np.mean(du[:, 0] > 0.99 * c.ddelta_max)
    ct = cross_track(states[:, 4:6], dense)
    print(f"steering at its rate limit in {sat:.0%} of the steps; cross-track to the unshifted path max "
          f"{ct.max():.3f} m")
    # OSQP occasionally stops at its iteration cap on this run (a few steps in 600, not at the
    # replans): those steps apply the shifted previous plan, within the rate limits as well
    failed = [i for i, cmd in enumerate(cmds) if not cmd.result.solved]
    print(f"QP failures at steps {failed} (replans at every 20th step)")
    assert len(failed) <= 0.02 * steps
    assert all(cmd.level == OK for i, cmd in enumerate(cmds) if i not in failed), \
        {cmd.message for cmd in cmds if cmd.level != OK}
    # the vehicle stays within 0.05 m (the offset) + 0.3 m of the original figure-eight
    assert ct.max() < 0.35
    # right after each replan the projection is next to the vehicle on the new path
    for k in replan_steps[1:]:
        ref0 = cmds[k].ref[0]
        assert math.hypot(ref0[4] - states[k, 4], ref0[5] - states[k, 5]) < 2.0


def test_figure_eight_untimed_is_tracked_within_0_3_m():
    x, y, dense = lemniscate(a=60.0, spacing=1.0)
    ref = UntimedPath(x, y, target_speed=15.0, name="figure_eight")
    r = simulate(ref, CFG)
    assert r.cfg.path.target_speed == 15.0
    plan = r.reference.plan
    ct = cross_track(r.states[:, 4:6], dense)
    vx = r.states[:, 0]
    print(f"figure-eight 1 m points: cross-track max {ct.max():.3f} m, rms {np.sqrt(np.mean(ct ** 2)):.3f} m, "
          f"Vx {vx.min():.2f}-{vx.max():.2f} m/s, plan {plan.duration:.1f} s for {plan.length:.1f} m, "
          f"{r.qp_failures} QP failures in {len(r.inputs)} steps")
    assert not r.aborted and r.qp_failures <= MAX_QP_FAILURES * len(r.inputs)
    assert ct.max() < 0.3
    assert vx.max() <= 15.0 + 0.05
    # curvature-limited: in the lobes (radius ~28 m) the speed is held near sqrt(a_lat R)
    assert plan.v.min() < 7.0 < plan.v.max()
    # the lap is completed: the run ends past the path's end, at vx_min, with the end reported
    assert vx[-1] == pytest.approx(PF.STOP_SPEED * CFG.constraints.vx_min, abs=0.1)
    assert r.levels[-1] == WARN and r.levels[0] == OK


def test_figure_eight_dense_noisy_points():
    x, y, dense = lemniscate(a=60.0, spacing=0.05, noise=0.01, seed=3)
    r = simulate(UntimedPath(x, y, target_speed=15.0), CFG)
    ct = cross_track(r.states[:, 4:6], dense)
    print(f"figure-eight 5 cm points, 1 cm noise: cross-track max {ct.max():.3f} m, rms {np.sqrt(np.mean(ct ** 2)):.3f}"
          f", {r.qp_failures} QP failures")
    assert not r.aborted and r.qp_failures <= MAX_QP_FAILURES * len(r.inputs) and ct.max() < 0.3
    # the vehicle keeps up with its planned speed (a reference anchored on the measured speed let
    # it fall to 5 m/s here) and completes the lap
    plan = r.reference.plan
    s_end = np.hypot(r.states[-1, 4] - plan.geom.x[-1], r.states[-1, 5] - plan.geom.y[-1])
    assert r.states[:, 0].max() > 0.9 * plan.v.max() and s_end < 5.0


def test_lpv_mpc_sim_on_an_untimed_csv(tmp_path):
    from lpv_mpc_av import cli
    x, y, dense = lemniscate(a=60.0, spacing=1.0)
    csv = tmp_path / "figure_eight.csv"
    csv.write_text("X,Y\n" + "\n".join(f"{float(a)!r},{float(b)!r}" for a, b in zip(x, y)) + "\n")
    out = tmp_path / "run"
    assert cli.main(["sim", "--scenario", str(csv), "--speed", "15", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["qp_failures"] <= MAX_QP_FAILURES * m["steps"] and not m["aborted"]
    assert m["cross_track_max_m"] < 0.3
    rows = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    ct = cross_track(np.column_stack([rows["X"], rows["Y"]]), dense)
    assert ct.max() < 0.3 and rows["Vx"].max() <= 15.05


# ---------------------------------------------------------------------------------- timed paths
def timed_figure_eight(v_lo=8.0, v_hi=17.0):
    """The figure-eight as a timed path whose speed swings between v_lo and v_hi twice per lobe."""
    x, y, dense = lemniscate(a=60.0, spacing=0.5)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    v = 0.5 * (v_lo + v_hi) + 0.5 * (v_hi - v_lo) * np.cos(2 * np.pi * 4 * s / s[-1])
    t = np.concatenate([[0.0], np.cumsum(2 * np.diff(s) / (v[1:] + v[:-1]))])
    return SplinePath(x, y, t=t, name="timed_figure_eight"), dense


def test_infeasible_timed_path_is_detected_and_followed_in_space():
    ref, dense = timed_figure_eight()
    cfg = CFG
    wp, _ = reference_waypoints(ref, ref.t_end, cfg.mpc.ts_ns, cfg.mpc.horizon)
    check = PF.check_timed(wp, cfg.constraints, cfg.path.feasibility_margin)
    print(f"timed figure-eight needs {check.accel_max:.2f} / {check.accel_min:.2f} m/s^2")
    assert not check.feasible and check.accel_max > 2.5 and "infeasible" in check.message
    r = simulate(ref, cfg, duration=ref.t_end)
    ct = cross_track(r.states[:, 4:6], dense)
    assert np.all(r.levels == WARN)          # every step says the path is followed in space
    assert r.qp_failures <= MAX_QP_FAILURES * len(r.inputs) and ct.max() < 0.3
    # ...at the path's own speeds where they are followable, slower where the lateral bound
    # (2 m/s^2 in the lobes' radius of about 28 m: 7.5 m/s) or the braking limit say so
    assert r.states[:, 0].max() <= 17.05 and r.states[:, 0].min() > 6.0
    # the same path chased in time (check off): metres behind, worse tracking
    chased = simulate(ref, cfg.replace(path=P.PathSettings(feasibility_margin=10.0)), duration=ref.t_end)
    lag = np.hypot(*(chased.states[:, 4:6] - np.column_stack([ref.sample(chased.t).x, ref.sample(chased.t).y])).T)
    ct_chased = cross_track(chased.states[:, 4:6], dense)
    print(f"followed in space: cross-track max {ct.max():.3f} m; chased in time: max {ct_chased.max():.3f} m, "
          f"{lag.max():.1f} m behind, {chased.qp_failures} QP failures")
    assert lag.max() > 2.0 and ct_chased.max() > ct.max()


def test_flags_of_planned_references():
    x = np.linspace(0, 50, 51)
    core = ControllerCore(CFG)
    wp = untimed_waypoints(x, 0 * x)
    cmd = core.compute(0, np.array([5.0, 0, 0, 0, 10.0, 0]), wp)
    assert cmd.level == OK and cmd.extra["coverage"] & PLANNED and not cmd.extra["coverage"] & PATH_END
    # the reference speed continues from the previous step's (5 m/s), braking toward vx_min
    cmd = core.compute(TS_NS, np.array([1.0, 0, 0, 0, 50.5, 0]), wp)
    assert cmd.extra["coverage"] & PATH_END and "reached the end of the path" in cmd.message
    assert np.all(np.diff(cmd.ref[:, 0]) < 0) and cmd.ref[0, 0] < 5.0
    cmd = ControllerCore(CFG).compute(0, np.array([1.0, 0, 0, 0, 50.5, 0]), wp)  # at the end from the start
    assert cmd.ref[:, 0].max() == pytest.approx(PF.STOP_SPEED * CFG.constraints.vx_min)
    assert np.all(np.diff(cmd.ref[:, 4]) > 0) and np.all(cmd.ref[:, 4] > 50.5)  # ahead, on the tangent
    ref, _ = timed_figure_eight()
    wp, _ = reference_waypoints(ref, 10.0, CFG.mpc.ts_ns, CFG.mpc.horizon)
    cmd = ControllerCore(CFG).compute(0, ref.initial_state(), wp)
    assert cmd.extra["coverage"] & INFEASIBLE_TIMED and cmd.level == WARN


@pytest.mark.parametrize("scenario", ["ramp", "parabola", "u_shape", "lane_change"])
def test_shipped_scenarios_are_feasible_timed_paths(scenario):
    """The thesis scenarios (and the lane change) keep going through the time-indexed reference:
    the whole run and every 4 s window the reference node streams."""
    ref = make_reference(scenario)
    for cfg in (CFG, P.thesis_preset(scenario)):
        wp, _ = reference_waypoints(ref, ref.sim_time, cfg.mpc.ts_ns, cfg.mpc.horizon)
        core = ControllerCore(cfg)
        assert not core.paths.handles(wp), wp._feasibility
        for k in range(0, len(wp) - 81, 37):
            win = Waypoints(wp.t_ns[k:k + 81], wp.x[k:k + 81], wp.y[k:k + 81], wp.yaw[k:k + 81])
            win.validate()
            assert not core.paths.handles(win), (k, win._feasibility)


# ---------------------------------------------------------------------------------- odometry
@pytest.mark.parametrize("fields", ["vy", "yaw_rate", "both"])
def test_kinematic_odometry_is_completed(fields):
    """Odometry without Vy and / or yaw rate (both sent as 0): the figure-eight is still tracked
    within 0.3 m with the default odometry_twist = auto; with 'measured' (taken as sent) a zero
    yaw rate makes the controller steer ever harder and lose the path."""
    x, y, dense = lemniscate(a=60.0, spacing=1.0)
    ref = UntimedPath(x, y, target_speed=15.0)

    def kinematic(m):
        if fields in ("vy", "both"):
            m[1] = 0.0
        if fields in ("yaw_rate", "both"):
            m[3] = 0.0
        return m

    def run(mode):
        # the thesis's ramp weights: the tight loop that a yaw rate taken as 0 throws off (the robust
        # default's slow steering shrugs it off: 0.24 m)
        cfg = fig8_cfg(15.0).replace(odometry_twist=mode, weights=P.THESIS_WEIGHTS["ramp"])
        wp = ref.planned(cfg).untimed_waypoints()
        steps = int(ref.planned(cfg).sim_time / 0.05)
        try:
            core, states, inputs, cmds = closed_loop(cfg, lambda k, c: wp, ref.planned(cfg).initial_state(), steps,
                                                     measure=kinematic)
        except Exception as exc:  # noqa: BLE001 - the plant leaving its domain counts as lost
            return None, math.inf, str(exc)
        return core, cross_track(states[:, 4:6], dense).max(), sum(not c.result.solved for c in cmds if c.result)

    core, ct, fails = run("auto")
    print(f"kinematic odometry ({fields} = 0), auto: cross-track max {ct:.3f} m, {fails} QP failures, "
          f"estimated {core.twist.filled}")
    assert ct < 0.3 and fails <= MAX_QP_FAILURES * 900
    if fields != "vy":
        assert core.twist.filled["yaw_rate"] > 500
    if fields == "yaw_rate":
        _, ct_raw, info = run("measured")
        print(f"  taken as sent: cross-track max {ct_raw:.3f} m ({info})")
        assert ct_raw > 1.0


def test_twist_completion_leaves_measured_values_alone():
    from lpv_mpc_controller.odometry import TwistCompletion
    tc = TwistCompletion("auto", 0.05)
    x0 = np.array([10.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert tc.complete(0, x0, None, None) is x0
    x1 = np.array([10.0, 0.05, 0.01, 0.2, 0.5, 0.0])   # a dynamic estimator's values: kept
    assert tc.complete(TS_NS, x1, None, None) is x1
    x2 = np.array([10.0, 0.0, 0.03, 0.0, 1.0, 0.0])    # yaw rate 0 while the heading turns
    out = tc.complete(2 * TS_NS, x2, None, None)
    assert out[3] == pytest.approx(0.02 / 0.05) and x2[3] == 0.0
    x3 = np.array([10.0, 0.0, 0.03, 0.0, 1.5, 0.0])    # straight: exact zeros stay
    assert tc.complete(3 * TS_NS, x3, None, None) is x3
    pred = np.zeros((31, 6))
    pred[:, 1] = np.linspace(0.0, 0.3, 31)
    out = tc.complete(4 * TS_NS, x3.copy(), 3 * TS_NS, pred)   # Vy from the MPC's prediction
    assert out[1] == pytest.approx(0.01)
    assert tc.complete(4 * TS_NS + 10 ** 9, x2, None, None) is x2  # after a gap: no estimate
    with pytest.raises(P.ParameterError, match="odometry_twist"):
        CFG.replace(odometry_twist="kinematic")


def test_path_settings_are_controller_parameters():
    from av_foundation.ros.params import controller_specs
    from lpv_mpc_av.ros_run import controller_params
    specs = {s.name: s for s in controller_specs()}
    yaml = P.load_ros_params(P.config_path("controller.yaml"), "controller")
    for name in list(P.PATH_RANGES) + ["stop_at_end", "odometry_twist"]:
        assert name in specs and specs[name].read_only and name in yaml, name
        assert specs[name].default == yaml[name], name
    for name in P.PATH_RANGES:  # the range the node declares is the one the dataclass enforces
        lo, hi = specs[name].lo, specs[name].hi
        assert P.PathSettings(**{name: lo}) and P.PathSettings(**{name: hi})
        for outside in (lo - max(1e-9, 1e-6 * abs(lo)), hi + max(1e-9, 1e-6 * abs(hi))):
            with pytest.raises(P.ParameterError, match=f"{name} = .* is outside"):
                P.PathSettings(**{name: outside})
    assert P.controller_config_from_params(yaml) == P.ControllerConfig()
    cfg = CFG.replace(path=P.PathSettings(target_speed=7.0, stop_at_end=False), odometry_twist="measured")
    assert P.controller_config_from_params(controller_params(cfg)) == cfg
    for bad, reason in (({"lateral_accel_max": 0.0}, "lateral_accel_max = 0.0 is outside"),
                        ({"stop_at_end": 1}, "stop_at_end must be true or false"),
                        ({"projection_window": -1.0}, "projection_window")):
        with pytest.raises(P.ParameterError, match=reason):
            P.PathSettings(**bad)


def test_follower_reset_forgets_the_path():
    x = np.linspace(0, 50, 51)
    core = ControllerCore(CFG)
    core.compute(0, np.array([5.0, 0, 0, 0, 10.0, 0]), untimed_waypoints(x, 0 * x))
    assert core.paths.plan is not None and core.paths.s == pytest.approx(10.0, abs=0.01)
    core.paths.reset()
    core.twist.reset()
    assert core.paths.plan is None and core.paths.s is None and core.paths.v_ref is None and core.twist.prev is None


def test_timed_paths_of_any_spacing_are_resampled_to_the_horizon():
    """A timed path with irregular, sparse stamps (0.2-0.7 s apart, the U-shape's turn at 15 m/s):
    the existing time interpolation resamples it to the horizon, it passes the feasibility check
    and is tracked as closely as the dense one."""
    ref = make_reference("u_shape")
    rng = np.random.default_rng(5)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 0.7, 400))])
    t = t[t < ref.t_end]
    s = ref.sample(t)
    t_ns = np.round(t * 1e9).astype(np.int64)
    wp = Waypoints(t_ns=t_ns, x=s.x, y=s.y, yaw=s.psi)
    cfg = CFG
    core = ControllerCore(cfg)
    assert wp.kind == TIMED and not core.paths.handles(wp)
    x0 = ref.sample([40.0])
    start = np.array([15.0, 0.0, x0.psi[0], 0.0, x0.x[0], x0.y[0]])
    k0 = int(40.0 / 0.05)
    plant = Plant(cfg.vehicle, start, substeps=4)
    states = []
    for k in range(k0, k0 + 800):   # 40 s .. 80 s: the whole semicircle
        cmd = core.compute(k * TS_NS, measure_state(plant.x), wp)
        assert cmd.level == OK and cmd.result.solved
        plant.step(cmd.u, 0.05)
        states.append(np.array(plant.x))
    ct = cross_track(np.array(states)[:, 4:6], ref.path_xy(0.05))
    print(f"U-shape turn from poses 0.2-0.7 s apart: cross-track max {ct.max():.3f} m")
    assert ct.max() < 0.1
