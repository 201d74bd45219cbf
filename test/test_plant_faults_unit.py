"""The real-time plant's fault bookkeeping (av_plant_sim.faults.Faults) without ROS: when the
watchdog takes over and lets go, the deceleration command and its clamp above the domain limit,
and a starvation that is neither integrated nor counted as command silence."""
import pytest

from av_plant_sim.faults import OK, WARN, Faults

NS = 1_000_000_000
MUG = 0.02 * 9.81


def faults(**kw):
    args = dict(command_timeout=0.25, deceleration=3.0, max_gap=1.0, vx_floor=0.55, mug=MUG)
    args.update(kw)
    return Faults(**args)


def test_watchdog_takes_over_after_the_timeout_and_lets_go_on_a_command():
    f = faults()
    u = (0.1, 1.0)
    assert f.input(0, u, 10.0, 0.005) == u          # no command yet: nothing to watch
    f.command(0)
    assert f.input(int(0.2 * NS), u, 10.0, 0.005) == u
    d, a = f.input(int(0.25 * NS), u, 10.0, 0.005)
    assert d == 0.1 and a == pytest.approx(MUG - 3.0)  # steering held, Vx' = a - mu g = -3
    assert f.fires == 1 and f.status(int(0.3 * NS))[0] == WARN
    assert "no command for 0.30 s" in f.status(int(0.3 * NS))[1]
    assert f.command(int(1.25 * NS)) == pytest.approx(1.0)
    assert f.status(int(1.3 * NS)) == (OK, "running") and f.info(None)["watchdog_s"] == pytest.approx(1.0)
    assert faults(command_timeout=0.0).input(10 * NS, u, 10.0, 0.005) == u  # 0 = off


def test_the_stop_lands_on_the_floor_and_holds():
    f = faults()
    f.command(0)
    d, a = f.input(NS, (0.0, 0.0), 0.56, 0.005)
    assert (a - MUG) * 0.005 == pytest.approx(0.55 - 0.56)  # the last substep lands on the floor
    assert f.input(NS, (0.0, 0.0), 0.55, 0.005) is None      # then the state is held


def test_a_starvation_is_not_silence():
    f = faults()
    f.command(0)
    assert not f.starved(int(0.9 * NS), int(0.9 * NS))
    assert f.starved(3 * NS, int(3.1 * NS))
    assert f.input(int(3.1 * NS), (0.0, 0.0), 10.0, 0.005) == (0.0, 0.0)  # silence counted 0.1 s only
    lvl, msg = f.status(int(3.2 * NS))
    assert lvl == WARN and "plant starved for 3.00 s (machine overloaded)" in msg
    assert f.info(None)["starvations"] == 1 and f.info(None)["starved_s"] == 3.0
    assert not faults(max_gap=0.0).starved(100 * NS, 100 * NS)  # 0 = integrate any gap
