"""The real-time policy on the node clock, without ROS (lpv_mpc_controller/realtime.py): driven
tick by tick with a fake node clock and a fake wall clock, at real-time factors 0.1 to 10 the
counters are those of real time (no misses when no tick is late on the node clock, steps =
ticks since the first command), a tick more than a period late counts one miss per due time it
passed, and the solver's wall-clock budget is scaled by 1 / real-time factor, never below the
real-time budget."""
import types

import numpy as np
import pytest

from av_foundation import params as P
from lpv_mpc_controller import realtime as R
from lpv_mpc_controller.core import ControllerCore
from lpv_mpc_controller.counters import Counters

CFG = P.default_controller_config()
TS_NS = CFG.mpc.ts_ns
BASE_BUDGET = CFG.mpc.time_budget * CFG.mpc.ts


class Host:
    def __init__(self, sim_time=True):
        self.cfg = CFG
        self.counters = Counters()
        self.sim_time = sim_time
        self.core = ControllerCore(CFG, realtime=True)
        self.inputs = types.SimpleNamespace(waypoints=object())
        self.last_cmd = self.last_used = None
        self.now_ns = 0
        self.late = []

    def get_clock(self):
        return types.SimpleNamespace(now=lambda: types.SimpleNamespace(nanoseconds=self.now_ns))

    def step(self, s, late=False):
        self.counters.steps += 1
        self.late.append(late)
        self.last_cmd, self.last_used = "cmd", s.t_ns
        return True

    def internal_error(self, where, exc):
        raise exc


def drive(host, node_ns, wall_s, monkeypatch):
    policy = R.Realtime(host)
    policy.accept(types.SimpleNamespace(t_ns=0))
    for n, w in zip(node_ns, wall_s):
        host.now_ns = int(n)
        monkeypatch.setattr(R.time, "perf_counter", lambda w=w: float(w))
        policy.on_tick()
    return policy


@pytest.mark.parametrize("rtf", [0.1, 0.5, 1.0, 2.0, 10.0])
def test_any_real_time_factor_gives_the_counters_of_real_time(rtf, monkeypatch):
    host = Host()
    k = np.arange(200)
    policy = drive(host, 7 * 10 ** 9 + k * TS_NS, 100.0 + k * CFG.mpc.ts / rtf, monkeypatch)
    n = host.counters
    assert n.steps == 200 and n.deadline_misses == 0 and not any(host.late)
    expected = BASE_BUDGET * max(1.0, 1.0 / rtf)
    assert host.core.mpc.budget_s == pytest.approx(expected, rel=0.06)
    assert policy.budget_scale >= 1.0


def test_late_ticks_count_one_miss_per_due_time_passed(monkeypatch):
    host = Host()
    # ticks due every period; the 6th starts 3.2 periods late (3 due times passed), then on time
    node = [i * TS_NS for i in range(5)] + [int((5 + 3.2) * TS_NS)] + [(9 + i) * TS_NS for i in range(5)]
    drive(host, node, [0.5 * t / 1e9 for t in node], monkeypatch)
    n = host.counters
    assert n.steps == len(node) and n.deadline_misses == 3
    assert host.late == [False] * 5 + [True] + [False] * 5
    # steps + misses = the periods of node clock since the first command
    assert n.steps + n.deadline_misses == (node[-1] - node[0]) // TS_NS + 1
    # a tick up to (not) a full period late is no miss: clock jitter of a /clock at 50 Hz
    host2 = Host()
    drive(host2, [0, int(1.9 * TS_NS), 2 * TS_NS + 1, 3 * TS_NS], [0, 1, 2, 3], monkeypatch)
    assert host2.counters.deadline_misses == 0


def test_a_clock_that_goes_back_reanchors_the_deadlines(monkeypatch):
    host = Host()
    # 5 ticks at 100..104 Ts, the simulator restarts at 10 Ts, then a tick 2 periods late (17)
    node = [(100 + i) * TS_NS for i in range(5)] + [(10 + i) * TS_NS for i in range(5)] + [17 * TS_NS]
    drive(host, node, range(len(node)), monkeypatch)
    assert host.counters.steps == 11 and host.counters.deadline_misses == 2
    assert host.late == [False] * 10 + [True]


def test_nothing_is_counted_before_the_first_command(monkeypatch):
    host = Host()
    host.inputs.waypoints = None  # no path: ticks run, no step
    policy = R.Realtime(host)
    for i in range(50):
        host.now_ns = i * 3 * TS_NS  # every tick late by two periods
        monkeypatch.setattr(R.time, "perf_counter", lambda i=i: float(i))
        policy.on_tick()
    assert host.counters.deadline_misses == 0 and host.counters.steps == 0


def test_real_time_keeps_the_budget(monkeypatch):
    host = Host(sim_time=False)
    k = np.arange(50)
    drive(host, k * TS_NS, k * CFG.mpc.ts * 3.0, monkeypatch)  # (a slow wall clock is ignored)
    assert host.core.mpc.budget_s == BASE_BUDGET


def test_the_budget_reaches_the_solver():
    core = ControllerCore(CFG, realtime=True)
    x = np.array([10.0, 0, 0, 0, 0, 0])
    from av_foundation.waypoints import Waypoints
    t = np.arange(40, dtype=np.int64) * TS_NS
    core.compute(0, x, Waypoints(t_ns=t, x=10.0 * t / 1e9, y=0.0 * t, yaw=0.0 * t))
    R.set_time_budget(core.mpc, 3 * BASE_BUDGET)
    qp = core.mpc._qp
    assert core.mpc.budget_s == 3 * BASE_BUDGET
    if qp.ext is not None:
        assert qp.ext.get_settings().time_limit == pytest.approx(0.9 * 3 * BASE_BUDGET)
