"""Reference scenarios (docs/model.md), CSV paths, waypoint sampling and the horizon reference."""
import math

import numpy as np
import pytest

from av_foundation.msg_math import wire_yaw
from av_foundation.references import ReferenceError, UShape, load_csv_path, make_reference
from av_foundation.waypoints import EXTRAPOLATED, IN_PAST, WaypointError, Waypoints
from lpv_mpc_controller.horizon import horizon_reference
from reference_publisher.sampling import sample_waypoints


def test_ramp_and_parabola_follow_spec_equations():
    t = np.linspace(0, 50, 101)
    r = make_reference("ramp").sample(t)
    assert np.allclose(r.x, 15 * t) and np.allclose(r.y, 15 * t)
    assert np.allclose(r.psi, math.pi / 4) and np.allclose(r.v, 15 * math.sqrt(2))
    p = make_reference("parabola").sample(t)
    assert np.allclose(p.y, 750 / 900 ** 2 * (15 * t) ** 2 + 250)
    # heading is the tangent, yaw rate its derivative
    assert np.allclose(np.tan(p.psi), 2 * 750 / 900 ** 2 * 15 * t)
    dpsi = np.gradient(p.psi, t)
    assert np.allclose(p.psidot[1:-1], dpsi[1:-1], atol=2e-4)


def test_u_shape_geometry():
    u = UShape()
    assert u.length() == pytest.approx(1985.4, abs=0.1)
    assert u.t_end == pytest.approx(132.36, abs=0.01) and u.sim_time == 140.0
    s = u.sample([0.0, 40.0, u.t_end / 2, u.t_end])
    assert (s.x[0], s.y[0], s.psi[0]) == (0.0, 250.0, 0.0)
    assert (s.x[1], s.y[1]) == (600.0, 250.0)
    assert s.x[2] == pytest.approx(850.0) and s.y[2] == pytest.approx(500.0)
    assert s.psi[2] == pytest.approx(math.pi / 2) and s.psidot[2] == pytest.approx(15 / 250)
    assert s.x[3] == pytest.approx(0.0, abs=1e-9) and s.y[3] == pytest.approx(750.0)
    assert s.psi[3] == pytest.approx(math.pi)


def test_reference_extends_along_final_tangent():
    u = UShape()
    s = u.sample([u.t_end + 2.0])
    assert s.x[0] == pytest.approx(-30.0) and s.y[0] == pytest.approx(750.0)
    assert s.psidot[0] == 0.0 and s.v[0] == 15.0


def test_csv_paths_timed_and_untimed(tmp_path):
    timed = tmp_path / "timed.csv"
    t = np.linspace(0, 10, 21)
    timed.write_text("t,X,Y\n" + "\n".join(f"{a},{10 * a},{0.5 * a * a}" for a in t))
    ref = load_csv_path(timed)
    s = ref.sample([5.0])
    assert s.x[0] == pytest.approx(50.0, abs=1e-6) and s.y[0] == pytest.approx(12.5, abs=1e-3)
    untimed = tmp_path / "untimed.csv"
    untimed.write_text("\n".join(f"{x},{0.0}" for x in range(0, 101, 10)))
    # untimed: the controller's planner sets the speed (target 5 m/s, braking to 1.1 vx_min at
    # the end, see docs/paths.md)
    ref2 = load_csv_path(untimed, speed=5.0)
    assert ref2.untimed and ref2.target_speed == 5.0
    assert ref2.sample([10.0]).x[0] == pytest.approx(50.0, abs=1e-6)
    dec = min(0.6 * 4.0, 0.5 * 0.1 * 30)           # planned braking [m/s^2] (docs/paths.md)
    brake = (5.0 ** 2 - 1.1 ** 2) / (2 * dec)       # braking distance [m] to 1.1 vx_min
    assert ref2.t_end == pytest.approx((100 - brake) / 5.0 + (5.0 - 1.1) / dec, rel=1e-3)
    assert load_csv_path(untimed).target_speed is None  # the controller's target_speed
    with pytest.raises(ReferenceError, match="positive"):
        load_csv_path(untimed, speed=-1.0)
    dup = tmp_path / "dup.csv"
    dup.write_text("X,Y\n0,0\n1,0\n1,0\n2,0\n")
    with pytest.raises(ReferenceError, match="repeated points: poses 1 and 2"):
        load_csv_path(dup)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,X,Y\n0,0,0\n0,1,1\n")
    with pytest.raises(ReferenceError, match="strictly increasing"):
        load_csv_path(bad)
    with pytest.raises(ReferenceError, match="unknown scenario"):
        make_reference("figure_eight")


def test_waypoints_carry_wire_numbers_and_horizon_is_window_independent():
    ref = make_reference("u_shape")
    wp = sample_waypoints(ref, 0, 3000, 50_000_000)
    assert wp.t_ns.dtype == np.int64 and wp.t_ns[1] == 50_000_000
    assert all(wp.yaw[k] == wire_yaw(ref.sample([k * 0.05]).psi[0]) for k in (0, 1500, 2900))
    t_ns = 1700 * 50_000_000
    full, flag = horizon_reference(wp, t_ns, 50_000_000, 10, math.pi)
    win, flag2 = horizon_reference(wp.window(t_ns - 300_000_000, 40), t_ns, 50_000_000, 10, math.pi)
    assert flag == flag2 == 0
    assert np.array_equal(full, win)  # bit-identical, whatever the window


def test_horizon_heading_is_taken_modulo_two_pi():
    t_ns = np.arange(20, dtype=np.int64) * 50_000_000
    yaw = np.array([wire_yaw(math.pi - 0.02 + 0.01 * k) for k in range(20)])  # crosses +pi
    wp = Waypoints(t_ns, np.arange(20.0), np.zeros(20), yaw)
    ref, _ = horizon_reference(wp, 0, 50_000_000, 10, psi_now=-math.pi + 0.005)  # measured: wrapped
    # the reference is placed next to the current heading and continues smoothly
    assert np.all(np.abs(ref[:, 2] - (-math.pi + 0.005)) < 0.2)
    assert np.allclose(np.diff(ref[:, 2]), 0.01)
    assert np.allclose(ref[:, 3], 0.2)  # 0.01 rad per 0.05 s


def test_horizon_reference_flags_and_waypoint_validation():
    t_ns = np.arange(5, dtype=np.int64) * 50_000_000
    wp = Waypoints(t_ns, np.arange(5.0), np.zeros(5), np.zeros(5))
    _, flag = horizon_reference(wp, 0, 50_000_000, 10, 0.0)
    assert flag & EXTRAPOLATED
    _, flag = horizon_reference(wp, 10**9, 50_000_000, 10, 0.0)
    assert flag & IN_PAST
    with pytest.raises(WaypointError, match="at least 2"):
        Waypoints(t_ns[:1], np.zeros(1), np.zeros(1), np.zeros(1)).validate()
    with pytest.raises(WaypointError, match="strictly increasing"):
        Waypoints(t_ns[::-1].copy(), np.zeros(5), np.zeros(5), np.zeros(5)).validate()
    with pytest.raises(WaypointError, match="non-finite"):
        Waypoints(t_ns, np.full(5, np.nan), np.zeros(5), np.zeros(5)).validate()


def test_grid_fast_path_equals_interpolation():
    """Waypoints on the control grid skip interpolation; a denser path through the same knots
    (interpolated) must give bit-identical horizon references."""
    ref = make_reference("parabola")
    on_grid = sample_waypoints(ref, 0, 400, 50_000_000)
    dense = sample_waypoints(ref, 0, 800, 25_000_000)
    for k in (0, 17, 250):
        a, _ = horizon_reference(on_grid, k * 50_000_000, 50_000_000, 10, 0.3)
        b, _ = horizon_reference(dense, k * 50_000_000, 50_000_000, 10, 0.3)
        assert np.array_equal(a, b)
