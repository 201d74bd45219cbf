"""The ROS-free parts of the controller node: ControllerCore.checkpoint / restore (the node probes
the core before its first command), the typed counters record, fault injection."""
import dataclasses

import numpy as np
import pytest

from av_foundation.msg_math import NS_PER_S
from av_foundation.params import ControllerConfig
from av_foundation.waypoints import Waypoints
from lpv_mpc_controller.core import ERROR, OK, WARN, Command, ControllerCore
from lpv_mpc_controller.counters import Counters, Figures, summary

TS = 50_000_000


def _cfg(**mpc):
    cfg = ControllerConfig()
    return cfg.replace(mpc=dataclasses.replace(cfg.mpc, horizon=10, control_horizon=10, **mpc))


def _line(n=200):
    t = np.arange(n, dtype=np.int64) * TS
    return Waypoints(t_ns=t, x=10.0 * t / NS_PER_S, y=np.zeros(n), yaw=np.zeros(n))


def _state(k):
    return np.array([10.0, 0.0, 0.0, 0.0, 10.0 * k * TS / NS_PER_S, 0.05])


@pytest.mark.parametrize("mpc", [{}, {"actuation_delay": 0.1, "servo_tau": 0.05}])
def test_restore_undoes_refused_probes(mpc):
    """Refused steps (a NaN state, a stamp that goes back, no path) then restore: the next steps
    equal a fresh core's, and the history they changed is back (with a delay and a servo, the
    refused commands entered the delay compensator's history)."""
    cfg = _cfg(**mpc)
    wp = _line()
    fresh, probed = ControllerCore(cfg), ControllerCore(cfg)
    cp = probed.checkpoint()
    bad = _state(1)
    bad[0] = np.nan
    for t, x, w in ((TS, bad, wp), (2 * TS, _state(2), None), (3 * TS, bad, wp)):
        assert probed.compute(t, x, w).safe
    assert probed.safe_count == 3 and len(probed.delay.sent) > 0
    assert not np.array_equal(probed.u_prev, fresh.u_prev)
    probed.restore(cp)
    assert probed.safe_count == 0 and np.array_equal(probed.u_prev, fresh.u_prev)
    assert list(probed.delay.sent) == list(fresh.delay.sent) and list(probed.delay.servo) == list(fresh.delay.servo)
    for k in range(4, 9):
        a, b = fresh.compute(k * TS, _state(k), wp), probed.compute(k * TS, _state(k), wp)
        assert not a.safe and np.array_equal(a.u, b.u), k


def test_checkpoint_is_a_copy():
    core = ControllerCore(_cfg())
    cp = core.checkpoint()
    core.u_prev[:] = 7.0
    core.restore(cp)
    assert core.u_prev[0] != 7.0
    core.u_prev[:] = 8.0
    core.restore(cp)
    assert core.u_prev[0] != 8.0  # restore copies too: the checkpoint can be restored twice


DOCUMENTED_STATUS = ("steps ok warn error safe fallback qp_failures deadline_misses out_of_order future_states "
                     "duplicates superseded resent wait_timeouts bad_paths frame_errors internal_errors "
                     "qos_incompatible").split()


def test_counters_record():
    n = Counters()
    assert list(n.status_values()) == DOCUMENTED_STATUS  # docs/controller_node.md, "Diagnostics"
    assert len(n.as_dict()) == 25 and set(DOCUMENTED_STATUS) < set(n.as_dict())
    for level in (OK, WARN, ERROR, 7):
        n.count_level(level)
    assert (n.ok, n.warn, n.error) == (1, 1, 2)
    n.count_step(Command(u=np.zeros(2), level=ERROR, safe=True), qp_failures=4)
    n.deadline_misses += 1  # counted per tick by the real-time policy (test_sim_time_realtime.py)
    assert (n.steps, n.error, n.safe, n.qp_failures, n.deadline_misses, n.fallback) == (1, 3, 1, 4, 1, 0)
    assert n.line().startswith("1 steps: 1 ok, 1 warn, 3 error, 1 safe, 4 QP failures, 1 deadline misses")
    fig = Figures()
    fig.record(5.0, 2.0, 1.0, safe=False)
    fig.record(9.0, 1.0, None, safe=True)  # the safe command's latency is not a maximum
    s = summary(n, fig)
    assert s["latency_max_ms"] == 5.0 and s["step_ms_max"] == 2.0 and s["solve_ms_mean"] == 1.0
    assert s["steps"] == 1 and fig.latency_ms == 9.0


def test_fault_injector_names_where():
    from lpv_mpc_controller.faults import FaultInjector, InjectedFault
    f = FaultInjector("path@1")
    assert f and f.spec == "path@1"
    with pytest.raises(InjectedFault, match="injected fault in path #1"):
        f.maybe_raise("path")
    f.maybe_raise("path")
    f.maybe_raise("step")
