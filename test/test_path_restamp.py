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


class HeldExecutor:
    """An executor whose jobs run only when the test says so (no timing in the test)."""

    def __init__(self):
        from concurrent.futures import Future
        self.Future, self.jobs = Future, []

    def submit(self, fn, *args):
        f = self.Future()
        self.jobs.append((f, fn, args))
        return f

    def run_all(self):
        for f, fn, args in self.jobs:
            if f.set_running_or_notify_cancel():
                f.set_result(fn(*args))
        self.jobs = []


def test_a_background_replan_keeps_the_old_plan_until_the_new_one_is_ready():
    ts = CFG.mpc.ts_ns
    core = ControllerCore(CFG)
    ex = HeldExecutor()
    core.paths.plan_in_background(ex)
    a = _untimed(0)
    core.compute(0, _state(0), a)  # the first plan: made in the step
    plan_a = core.paths.plan
    assert plan_a is not None and not ex.jobs
    b = _untimed(10 ** 9, dy=0.5)
    for k in (1, 2):  # the new plan is not ready: the steps answer with the plan in use
        cmd = core.compute(k * ts, _state(k), b)
        assert core.paths.plan is plan_a and core.paths.source is a and cmd.u is not None
    assert len(ex.jobs) == 1  # submitted once, not at every step
    ex.run_all()
    core.compute(3 * ts, _state(3), b)
    assert core.paths.plan is not plan_a and core.paths.source is b and core.paths.replans == 2
    # the same as planned in the step
    sync = ControllerCore(CFG)
    sync.compute(0, _state(0), b)
    assert np.array_equal(core.paths.plan.v, sync.paths.plan.v)
    # a superseded pending plan is dropped; back to the path in use: nothing pending
    core.compute(4 * ts, _state(4), _untimed(0, dy=1.0))
    assert core.paths.pending is not None
    core.compute(5 * ts, _state(5), _untimed(5, dy=0.5))  # the geometry in use again
    assert core.paths.pending is None and ex.jobs[0][0].cancelled()
