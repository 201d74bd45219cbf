"""Re-stamped paths (Nav2-style planners stamp each publication anew): an untimed path with the
same geometry is the same path for the controller's follower (plan object and projection kept,
not re-planned), whatever its stamps; a changed geometry, or a changed timed path, is re-planned."""
import numpy as np

from av_foundation import params as P
from av_foundation.waypoints import Waypoints
from lpv_mpc_controller.core import ControllerCore
from lpv_mpc_controller.path_following import path_key

CFG = P.default_controller_config()


def _untimed(stamp_ns: int, dy: float = 0.0) -> Waypoints:
    s = np.linspace(0.0, 200.0, 401)
    x, y = s, 5.0 * np.sin(s / 40.0) + dy
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    return Waypoints(t_ns=np.full(s.shape, stamp_ns, dtype=np.int64), x=x.copy(), y=y.copy(), yaw=yaw)


def _state(k: int):
    return np.array([10.0, 0.0, 0.0, 0.0, 0.5 * k, 0.0])


def test_a_restamped_untimed_path_keeps_the_plan_and_the_projection():
    core = ControllerCore(CFG)
    ts = CFG.mpc.ts_ns
    core.compute(0, _state(0), _untimed(0))
    plan, replans = core.paths.plan, core.paths.replans
    assert plan is not None and replans == 1
    for k in range(1, 6):
        s_before = core.paths.s
        wp = _untimed(k * 10 ** 9 + 123)  # a new message: same x, y, new header stamp
        core.compute(k * ts, _state(k), wp)
        assert core.paths.plan is plan and core.paths.replans == 1
        assert core.paths.source is wp
        assert core.paths.s is not None and core.paths.s >= s_before  # the projection carried on
    core.compute(6 * ts, _state(6), _untimed(7 * 10 ** 9, dy=0.5))  # geometry changed: re-planned
    assert core.paths.plan is not plan and core.paths.replans == 2


def test_the_key_compares_geometry_and_frame_of_untimed_paths_and_stamps_of_timed_ones():
    a, b = _untimed(1), _untimed(2)
    assert path_key(a, "map") == path_key(b, "map")
    assert path_key(_untimed(1), "map") != path_key(_untimed(1), "odom")
    assert path_key(_untimed(1)) != path_key(_untimed(1, dy=1e-9))
    t = np.arange(5, dtype=np.int64) * 10 ** 8
    x = np.arange(5.0)
    timed = Waypoints(t_ns=t, x=x, y=0 * x, yaw=0 * x)
    shifted = Waypoints(t_ns=t + 10 ** 9, x=x.copy(), y=0 * x, yaw=0 * x)
    assert path_key(timed) != path_key(shifted)
    assert path_key(timed) == path_key(Waypoints(t_ns=t.copy(), x=x.copy(), y=0 * x, yaw=0 * x))


def test_the_key_is_computed_once_per_message():
    wp = _untimed(0)
    k = path_key(wp, "map")
    wp.x[0] = 99.0  # treated as immutable: the cached key stays
    assert path_key(wp) is k
