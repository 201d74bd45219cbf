"""The horizon reference's compiled kernel against its numpy reference (sampling.py), and the
repeated-stamp case that used to divide by zero.

Property (hypothesis): on any waypoint set (sorted stamps, repeats allowed; the horizon before
the first waypoint, across them, after the last; on the control grid or not) both paths agree to
1e-12 and neither emits a RuntimeWarning or a non-finite number.
"""
import math
import warnings

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from av_foundation.params import default_controller_config  # noqa: E402
from lpv_mpc_controller.core import ControllerCore  # noqa: E402
from lpv_mpc_controller import horizon as sampling  # noqa: E402
from av_foundation.waypoints import Waypoints, untimed_waypoints
from lpv_mpc_controller.horizon import horizon_reference, horizon_reference_numpy

PROPS = settings(max_examples=300, deadline=None, derandomize=True,
                 suppress_health_check=[HealthCheck.too_slow])
TS = 50_000_000


def _agree(wp, t_ns, ts_ns, n, psi):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning (divide by zero, invalid value) fails
        a, fa = horizon_reference_numpy(wp, t_ns, ts_ns, n, psi)
        b, fb = horizon_reference(wp, t_ns, ts_ns, n, psi)
    assert fa == fb
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    return a, fa


@st.composite
def waypoint_sets(draw):
    m = draw(st.integers(2, 40))
    gaps = draw(st.lists(st.integers(0, 3 * TS), min_size=m - 1, max_size=m - 1))  # 0: a repeated stamp
    t0 = draw(st.integers(-10**10, 10**10))
    t_ns = np.concatenate([[t0], t0 + np.cumsum(gaps)]).astype(np.int64)
    coord = st.floats(-1e4, 1e4, allow_nan=False)
    x = np.array(draw(st.lists(coord, min_size=m, max_size=m)))
    y = np.array(draw(st.lists(coord, min_size=m, max_size=m)))
    yaw = np.array(draw(st.lists(st.floats(-math.pi, math.pi), min_size=m, max_size=m)))
    return Waypoints(t_ns, x, y, yaw)


@pytest.mark.skipif(not sampling.COMPILED, reason="numba not available (the numpy path is the only one)")
@PROPS
@given(wp=waypoint_sets(), where=st.floats(-0.5, 1.5), ts_ns=st.sampled_from([TS, 20_000_000, 33_333_333]),
       n=st.integers(1, 40), psi=st.floats(-100.0, 100.0))
def test_compiled_horizon_reference_matches_numpy(wp, where, ts_ns, n, psi):
    span = int(wp.t_ns[-1] - wp.t_ns[0])
    t_ns = int(wp.t_ns[0]) + int(where * span) - int(0.2 * n * ts_ns * (where < 0))  # before, inside, after
    _agree(wp, t_ns, ts_ns, n, psi)


@pytest.mark.skipif(not sampling.COMPILED, reason="numba not available")
@PROPS
@given(m=st.integers(3, 60), k=st.integers(-5, 70), n=st.integers(1, 30), psi=st.floats(-10.0, 10.0))
def test_compiled_grid_path_matches_numpy(m, k, n, psi):
    """Validated waypoints on the control grid (the fast path without interpolation), with the
    horizon starting before, on and after them."""
    t = np.arange(m, dtype=np.int64) * TS
    s = np.linspace(0.0, 3.0, m)
    wp = Waypoints(t, 10.0 * s, np.sin(s), sampling._wrap(np.cos(s) * 4.0))
    wp.validate()
    a, _ = _agree(wp, k * TS, TS, n, psi)
    if 0 <= k and k + n + 2 <= m:  # on the grid: the knots themselves
        np.testing.assert_array_equal(a[:, 4], wp.x[k + 1:k + n + 1])


def test_repeated_stamp_is_finite_and_takes_its_first_waypoint():
    """A zero-length stamp interval (two poses at one stamp; an untimed path has only such
    intervals) used to divide by zero (RuntimeWarnings, NaN references): it now gives the
    interval's first waypoint."""
    t = np.array([0, TS, TS, 2 * TS], dtype=np.int64)
    wp = Waypoints(t, np.array([0.0, 1.0, 5.0, 6.0]), np.zeros(4), np.zeros(4))
    for fn in (horizon_reference_numpy, horizon_reference):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            ref, _ = fn(wp, 0, TS, 3, 0.0)
        assert np.all(np.isfinite(ref))
    untimed = untimed_waypoints([0.0, 1.0, 2.0], [0.0, 0.0, 1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ref, _ = horizon_reference_numpy(untimed, TS, TS, 5, 0.0)
    assert np.all(np.isfinite(ref))


def test_untimed_path_step_emits_no_runtime_warning(monkeypatch):
    """The controller samples an untimed path from its geometry only (PathFollower): the timed
    sampling, whose result it discarded, divided by the zero stamp intervals."""
    from lpv_mpc_controller import core as core_mod
    calls = []
    monkeypatch.setattr(core_mod, "horizon_reference", lambda *a: calls.append(a) or horizon_reference(*a))
    cfg = default_controller_config()
    core = ControllerCore(cfg)
    wp = untimed_waypoints(np.linspace(0.0, 200.0, 41), np.zeros(41))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for k in range(3):
            cmd = core.compute(k * cfg.mpc.ts_ns, [10.0, 0.0, 0.0, 0.0, 0.5 * k, 0.0], wp)
            assert cmd.result is not None and np.all(np.isfinite(cmd.ref))
    assert not calls  # no timed sampling of an untimed path


@pytest.mark.skipif(not sampling.COMPILED, reason="numba not available")
@PROPS
@given(vg=st.lists(st.floats(0.0, 40.0), min_size=2, max_size=50), s0=st.floats(-20.0, 200.0),
       v0=st.floats(0.5, 40.0), up=st.floats(0.0, 0.5), down=st.floats(0.0, 1.0), h=st.floats(0.05, 2.0),
       n=st.integers(1, 40))
def test_compiled_speed_march_matches_python(vg, s0, v0, up, down, h, n):
    """The untimed path's horizon (PathPlan.horizon): its compiled speed march against the
    Python loop it was, before, inside and past the planned profile."""
    from av_foundation.path_plan import _speed_march, speed_march_python
    a = (np.empty(n), np.empty(n))
    b = (np.empty(n), np.empty(n))
    speed_march_python(list(vg), s0, v0, 0.05, up, down, 1.0 / h, *a)
    _speed_march(np.array(vg), s0, v0, 0.05, up, down, 1.0 / h, *b)
    for x, y in zip(a, b):
        np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(not sampling.COMPILED, reason="numba not available")
@PROPS
@given(vals=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=12, max_size=120))
def test_compiled_domain_maxima_match_numpy(vals):
    """The per-step domain check's maxima (|Vx_ref|, |psidot_ref|), NaN included."""
    ref = np.array(vals[:len(vals) // 6 * 6]).reshape(-1, 6)
    expected = (np.max(np.abs(ref[:, 0])), np.max(np.abs(ref[:, 3])))
    got = sampling._abs_max_03(ref)
    for e, g in zip(expected, got):
        assert (math.isnan(e) and math.isnan(g)) or e == g
