"""One "covers" rule (lpv_mpc_controller.horizon.covers): a reference window covers the horizon of
the state stamped t when it reaches t + actuation_delay + (Np + 1) Ts. The lock-step node waits
for such a window and ``replay-check`` hands the replayed node the window the recorded node
waited for; with an actuation delay both must pick the same one."""
import types

import numpy as np
import pytest

from av_foundation.msg_math import NS_PER_S
from av_foundation.params import MPCSettings
from av_foundation.waypoints import Waypoints
from lpv_mpc_controller.horizon import covers, horizon_span_ns

TS = 50_000_000


def window(t0, t1):
    t = np.arange(t0, t1 + 1, TS, dtype=np.int64)
    x = 10.0 * t / NS_PER_S
    return Waypoints(t_ns=t, x=x, y=np.zeros_like(x), yaw=np.zeros_like(x))


def test_span_and_rule():
    s = MPCSettings(ts=0.05, horizon=10, control_horizon=10, actuation_delay=0.1)
    assert horizon_span_ns(s) == 11 * TS + 100_000_000
    t = NS_PER_S
    assert covers(window(t, t + horizon_span_ns(s)), t, s)
    assert not covers(window(t, t + horizon_span_ns(s) - TS), t, s)   # ends one period short
    assert not covers(window(t + TS, t + 3 * NS_PER_S), t, s)          # starts after t
    assert not covers(None, t, s) and not covers(window(t, t), t, s)   # nothing, one pose
    flat = Waypoints(t_ns=np.zeros(3, dtype=np.int64), x=np.arange(3.0), y=np.zeros(3), yaw=np.zeros(3))
    assert covers(flat, t, s)                                          # untimed: no window to wait for
    no_delay = MPCSettings(ts=0.05, horizon=10, control_horizon=10)
    assert covers(window(t, t + 11 * TS), t, no_delay) and not covers(window(t, t + 11 * TS), t, s)


@pytest.mark.ros
@pytest.mark.jazzy
@pytest.mark.parametrize("delay", [0.0, 0.1])
def test_replay_schedule_gives_the_window_the_lockstep_node_waits_for(delay):
    """Window A, recorded before the state, reaches t + (Np + 1) Ts but not the delay beyond it;
    window B, recorded after, covers it. The node waits for B when there is a delay; replay-check
    must give the replayed node B too (it used to give A: its rule left the delay out)."""
    rclpy = pytest.importorskip("rclpy")
    del rclpy
    from lpv_mpc_av.bag.replay_check import choose_windows
    from lpv_mpc_controller.inputs import StateIn
    from lpv_mpc_controller.lockstep import Lockstep
    s = MPCSettings(ts=0.05, horizon=10, control_horizon=10, actuation_delay=delay)
    t = 10 * NS_PER_S
    a, b = window(t - NS_PER_S, t + 11 * TS), window(t - NS_PER_S + TS, t + 3 * NS_PER_S)
    want = b if delay else a
    # replay-check: the state logged between the two windows
    (entry,) = choose_windows([(200, t, "msg", b"state")], [(100, a, b"A"), (300, b, b"B")], s)
    assert entry[3] is want and entry[4] == (b"B" if delay else b"A")
    # the lock-step node: the state waits for a covering window, then steps with it
    used = []
    host = types.SimpleNamespace(
        cfg=types.SimpleNamespace(mpc=s), counters=types.SimpleNamespace(waits=0),
        inputs=types.SimpleNamespace(waypoints=None), path_topic="/reference/path", last_cmd=None,
        set_waiting=lambda *a, **k: None, step=lambda st, path=None, **k: used.append(path[0]) or True)
    policy = Lockstep(host)
    host.inputs.waypoints = a
    policy.on_path(a, "map")
    policy.accept(StateIn(t, np.zeros(6), "map", 0.0, 0.0))
    assert used == ([] if delay else [a]) and host.counters.waits == (1 if delay else 0)
    host.inputs.waypoints = b
    policy.on_path(b, "map")
    assert used == [want] and not policy.queue


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.1, 0.5])
def test_the_offline_loop_streams_what_the_covers_rule_asks_of_its_last_step(delay):
    """lpv_mpc_av.sim samples its waypoints by the nodes' rule: the last step's horizon, delay
    included, is covered (with a 0.5 s delay the old count, Np + 3 steps, fell short)."""
    from av_foundation.references import make_reference
    from lpv_mpc_av.sim import reference_waypoints
    settings = MPCSettings(horizon=10, control_horizon=10, actuation_delay=delay)
    wp, steps = reference_waypoints(make_reference("ramp"), 2.0, settings.ts_ns, settings.horizon, settings)
    assert covers(wp, (steps - 1) * settings.ts_ns, settings)
    assert not covers(wp, (steps + 2) * settings.ts_ns, settings)  # and no more than that
