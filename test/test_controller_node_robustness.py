"""The controller node as a process over DDS: QoS of ordinary publishers, start-up waits,
ordering / future-stamp rules in both modes, frames, injected exceptions, diagnostics names and
rates, run-time refusal of use_sim_time in lock-step (docs/controller_node.md)."""
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from test_ros_nodes import Probe, domain, on_path_state, start_node, straight_path, wait_for  # noqa: E402

from lpv_mpc_av import procs  # noqa: E402
from waits import patient  # noqa: E402
from av_foundation.msg_math import NS_PER_S  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

TS = 50_000_000
SMALL = ["-p", "horizon:=10", "-p", "control_horizon:=10"]


def _s(t_ns):
    return f"{t_ns / NS_PER_S:.3f} s"


def debug_for(probe, t_ns):
    with probe.lock:
        return next((d for d in probe.diags if d[2].get("state_stamp_ns") == str(t_ns)), None)


def commands_for(probe, t_ns):
    with probe.lock:
        return [c for c in probe.commands if c[0] == t_ns]


def keep_publishing_until_answered(probe, pub, make_msg, timeout=8.0):
    """Best-effort publishers may lose the first messages while the reader matches: publish a
    fresh state every 0.1 s until one is answered; returns (stamp, debug values)."""
    end = time.monotonic() + patient(timeout)
    stamps = []
    while time.monotonic() < end:
        t = time.time_ns()
        stamps.append(t)
        pub.publish(make_msg(t))
        time.sleep(0.1)
        for s in stamps:
            d = debug_for(probe, s)
            if d is not None and commands_for(probe, s):
                return s, d
    raise AssertionError(f"no state answered; last statuses {probe.statuses[-3:]}")


def stop_ok(ctl):
    code = ctl.stop()
    text = ctl.log_text()
    assert code == 0, text
    assert "Traceback" not in text, text
    return text


# ---------------------------------------------------------------- QoS
def test_every_ordinary_publisher_qos_is_heard(tmp_path):
    """Default-QoS and transient-local path publishers x reliable and best-effort odometry
    publishers all reach the controller with its default QoS (realtime mode, the default)."""
    from nav_msgs.msg import Odometry, Path
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    dom = domain(21)
    ctl = start_node("controller", SMALL, dom, tmp_path)
    probe = Probe(dom)
    try:
        assert wait_for(probe.connected, 30.0), ctl.log_text()
        C = probe.C
        paths = {"default": QoSProfile(depth=10),
                 "transient_local": QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                               durability=DurabilityPolicy.TRANSIENT_LOCAL)}
        odoms = {"reliable": QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
                 "best_effort": QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)}
        origin = time.time_ns()
        for i, (pname, pq) in enumerate(paths.items()):
            for oname, oq in odoms.items():
                frame = f"frame_{pname}_{oname}"  # the path must be the new one: else a frame ERROR
                ppub = probe.node.create_publisher(Path, "/reference/path", pq)
                opub = probe.node.create_publisher(Odometry, "/vehicle/state", oq)
                assert wait_for(lambda: ppub.get_subscription_count() >= 1 and opub.get_subscription_count() >= 1,
                                20.0), (pname, oname)
                t = np.arange(origin - NS_PER_S, origin + 120 * NS_PER_S, TS, dtype=np.int64)
                x = 10.0 * (t - origin) / NS_PER_S
                ppub.publish(C.path_msg(t, x, np.zeros_like(x), np.zeros_like(x), frame))
                time.sleep(0.3)
                stamp, (level, msg, values) = keep_publishing_until_answered(
                    probe, opub, lambda s: C.state_msg(s, on_path_state(s, origin), frame))
                assert level == 0, (pname, oname, msg)
                assert values["qp_status"] != "none"
                probe.node.destroy_publisher(ppub)
                probe.node.destroy_publisher(opub)
        assert ctl.popen.poll() is None
    finally:
        probe.close()
        stop_ok(ctl)


def test_latched_path_before_start_override_and_incompatible_qos(tmp_path):
    """A path latched before the controller started reaches it; the state QoS follows ROS's
    override parameter; a publisher it cannot match is an ERROR on /diagnostics."""
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    dom = domain(22)
    probe = Probe(dom)
    ctl = None
    try:
        origin = time.time_ns()
        probe.publish_path(*straight_path(origin - NS_PER_S, origin + 120 * NS_PER_S, origin_ns=origin),
                           frame_id="latched")
        ctl = start_node("controller", SMALL + ["-p", "qos_overrides./vehicle/state.subscription.reliability:=reliable"],
                         dom, tmp_path)
        assert wait_for(probe.connected, 30.0), ctl.log_text()
        infos = probe.node.get_subscriptions_info_by_topic("/vehicle/state")
        assert [i.qos_profile.reliability for i in infos] == [ReliabilityPolicy.RELIABLE]
        be = probe.node.create_publisher(Odometry, "/vehicle/state", QoSProfile(depth=10,
                                                                              reliability=ReliabilityPolicy.BEST_EFFORT))
        st = probe.status_with("incompatible QoS on /vehicle/state", level=2, timeout=10.0)
        if st is None:
            # the ERROR status is published once, when the event comes; a reader that loses it
            # (once in a CI run, reader matched and all: not understood) still finds the event in
            # every later status: the count and last_error
            later = probe.status_with("", timeout=5.0)
            with probe.lock:
                st = next((x for x in reversed(probe.statuses)
                           if "incompatible QoS on /vehicle/state" in x[3].get("last_error", "")), None)
            assert later and st, probe.statuses[-3:]
            print("the one-off ERROR status was not seen; last_error of a later status:", st[3]["last_error"])
            assert "RELIABILITY" in st[3]["last_error"] and int(st[3]["qos_incompatible"]) >= 1
        else:
            assert "RELIABILITY" in st[2] and int(st[3]["qos_incompatible"]) >= 1
        probe.node.destroy_publisher(be)
        # the reliable state in the latched path's frame: tracked (the latched path arrived)
        stamp, (level, msg, _v) = keep_publishing_until_answered(
            probe, probe.state_pub, lambda s: probe.C.state_msg(s, on_path_state(s, origin), "latched"))
        assert level == 0, msg
        assert "incompatible QoS on /vehicle/state" in ctl.log_text()  # logged at ERROR
        assert "[ERROR]" in [ln for ln in ctl.log_text().splitlines() if "incompatible QoS" in ln][0]
    finally:
        probe.close()
        if ctl is not None:
            stop_ok(ctl)


# ---------------------------------------------------------------- realtime rules
def test_realtime_ordering_future_and_frames(tmp_path):
    dom = domain(23)
    # state_timeout long: no stale-state ERROR steps while the test pauses between states
    ctl = start_node("controller", SMALL + ["-p", "future_tolerance:=0.5", "-p", "state_timeout:=60.0"], dom,
                     tmp_path)
    probe = Probe(dom)
    try:
        assert wait_for(probe.connected, 30.0), ctl.log_text()
        origin = time.time_ns()
        probe.publish_path(*straight_path(origin - NS_PER_S, origin + 120 * NS_PER_S, origin_ns=origin))
        time.sleep(0.3)
        t1 = time.time_ns()
        probe.publish_state(t1, on_path_state(t1, origin))
        (_c, (level, msg, _v)) = probe.answer(t1)
        assert level == 0, msg
        # older than the latest: dropped, WARN, no command
        t_old = t1 - 100_000_000
        probe.publish_state(t_old, on_path_state(t_old, origin))
        assert probe.status_with(f"{_s(t_old)} is older than the latest", level=1), probe.statuses[-3:]
        # 2 s ahead of the node clock: refused alone, WARN
        t_fut = time.time_ns() + 2 * NS_PER_S
        probe.publish_state(t_fut, on_path_state(t_fut, origin))
        st = probe.status_with(f"state stamped {_s(t_fut)} is", level=1)
        assert st and "ahead of the node clock" in st[2], probe.statuses[-3:]
        assert "ahead of the node clock" in st[3]["last_warn"]
        # ... and did not move the latest stamp: the next real state is answered normally
        t2 = time.time_ns()
        probe.publish_state(t2, on_path_state(t2, origin))
        (_c, (level, msg, values)) = probe.answer(t2)
        assert level == 0, msg
        assert int(values["out_of_order"]) >= 1 and int(values["future_states"]) >= 1
        assert not commands_for(probe, t_old) and not commands_for(probe, t_fut)
        # a state in another frame than the path: ERROR naming both, the safe command
        time.sleep(0.06)
        t3 = time.time_ns()
        probe.publish_state(t3, on_path_state(t3, origin), frame_id="odom")
        (_c, (level, msg, values)) = probe.answer(t3)
        assert level == 2 and "'odom'" in msg and "'map'" in msg, msg
        assert values["qp_status"] == "none"
        text = ctl.log_text()
        assert any("[WARN]" in ln and "older than the latest" in ln for ln in text.splitlines()), text
        assert any("[ERROR]" in ln and "'odom'" in ln for ln in text.splitlines()), text
    finally:
        probe.close()
        stop_ok(ctl)


# ---------------------------------------------------------------- lock-step rules
def lockstep_step(probe, t, origin, **kw):
    probe.publish_clock(t)
    probe.publish_state(t, on_path_state(t, origin), **kw)


def test_lockstep_rules_namespace_diagnostics_and_use_sim_time(tmp_path):
    dom = domain(24)
    ctl = start_node("controller", SMALL + ["-p", "mode:=lockstep", "-r", "__ns:=/car1"], dom, tmp_path)
    probe = Probe(dom, ns="/car1")
    try:
        assert wait_for(probe.connected, 30.0), ctl.log_text()
        origin = 1_000 * NS_PER_S
        probe.publish_path(*straight_path(origin - NS_PER_S, origin + 60 * NS_PER_S, origin_ns=origin))
        probe.publish_clock(origin, subscribers=2)
        time.sleep(0.3)
        t = origin
        probe.publish_state(t, on_path_state(t, origin))
        (_c, (level, msg, values)) = probe.answer(t, timeout=10.0)
        assert level == 0, msg
        assert float(values["latency_ms"]) >= 0.0  # wall time from receive to command
        # an older state: dropped with a WARN (no command, and a diagnostic this time)
        probe.publish_state(t - TS, on_path_state(t - TS, origin))
        st = probe.status_with(f"{_s(t - TS)} is older than the latest", level=1)
        assert st and st[0] == "/car1/controller: mpc", st
        # a state 3 s ahead of the clock (at t): refused alone
        t_fut = t + 3 * NS_PER_S + 7_000_000  # not one of the steps below
        probe.publish_state(t_fut, on_path_state(t_fut, origin))
        assert probe.status_with(f"state stamped {_s(t_fut)} is", level=1), probe.statuses[-3:]
        # the plant's next state is answered
        n_status0 = len(probe.statuses)
        wall0 = time.monotonic()
        steps = 60
        for k in range(1, steps + 1):
            lockstep_step(probe, t + k * TS, origin)
            (_c, (level, msg, _v)) = probe.answer(t + k * TS, timeout=10.0)
            assert level == 0, (k, msg)
        wall = time.monotonic() - wall0
        time.sleep(0.2)
        with probe.lock:
            statuses = probe.statuses[n_status0:]
            debug = [d for d in probe.diags if origin < int(d[2]["state_stamp_ns"]) <= t + steps * TS]
        assert len(debug) == steps  # one controller/debug message per step
        # /diagnostics: ~1 Hz of node clock (3 s simulated) + wall-clock repeats + level changes
        assert len(statuses) <= 3 + int(wall) + 4, (len(statuses), wall)
        assert all(s[0] == "/car1/controller: mpc" for s in statuses)
        assert not commands_for(probe, t - TS) and not commands_for(probe, t_fut)
        # use_sim_time may not be switched off in lock-step
        (res,) = probe.set_params(use_sim_time=False)
        assert not res.successful and "lockstep" in res.reason
        assert probe.get_params("use_sim_time") == [True]
        t_next = t + (steps + 1) * TS
        lockstep_step(probe, t_next, origin)
        (_c, (level, msg, _v)) = probe.answer(t_next, timeout=10.0)
        assert level == 0, msg
    finally:
        probe.close()
        stop_ok(ctl)


def test_lockstep_wait_is_bounded_by_the_first_receive(tmp_path):
    """Re-sending the same state does not restart the wait: before the first command the WARN
    becomes an ERROR after lockstep_wait (still no command); after it, the safe command."""
    dom = domain(25)
    ctl = start_node("controller", SMALL + ["-p", "mode:=lockstep", "-p", "lockstep_wait:=1.0"], dom, tmp_path)
    probe = Probe(dom)
    try:
        assert wait_for(probe.connected, 30.0), ctl.log_text()
        origin = 500 * NS_PER_S
        t = origin
        probe.publish_clock(t, subscribers=2)
        end = time.monotonic() + patient(6.0)
        st = None
        while time.monotonic() < end and not st:  # the plant re-sends every 0.3 s; no reference at all
            probe.publish_state(t, on_path_state(t, origin))
            time.sleep(0.3)
            st = probe.status_with("no command yet: waiting for a reference on /reference/path", level=2, timeout=0)
        assert st, ("no ERROR while the state was re-sent", probe.statuses[-3:])
        assert "no command yet: waiting for a reference on /reference/path" in st[3]["last_warn"]  # WARN first
        assert not probe.commands
        assert "[ERROR]" in ctl.log_text() and "no command yet" in ctl.log_text()
        # the reference arrives: the first command
        probe.publish_path(*straight_path(t - NS_PER_S, t + 2 * NS_PER_S, origin_ns=origin))
        probe.answer(t, timeout=10.0)
        # the next state's horizon is not covered by any path: the safe command after 1 s
        t2 = t + 40 * TS  # t + 2 s: the path ends at t + 2 s
        probe.publish_clock(t2)
        end = time.monotonic() + patient(3.0)
        while time.monotonic() < end and not commands_for(probe, t2):
            probe.publish_state(t2, on_path_state(t2, origin))
            time.sleep(0.3)
        (_c, (level, msg, values)) = probe.answer(t2, timeout=5.0)
        assert level == 2 and "lockstep_wait" in msg, msg
        assert values["qp_status"] == "none"
    finally:
        probe.close()
        stop_ok(ctl)


# ---------------------------------------------------------------- exceptions
# the controller process with a FaultInjector passed to its constructor (the production
# constructor injects nothing unless given one)
FAULTY_CONTROLLER = (
    "import sys; from av_foundation.ros.params import node_main; from lpv_mpc_controller import node as N; "
    "from lpv_mpc_controller.faults import FaultInjector; "
    "sys.exit(node_main(N.NODE_NAME, N.__doc__, N.specs(), "
    "lambda ctx, stop: N.ControllerNode(ctx, stop, faults=FaultInjector({spec!r})), sys.argv))")


def test_injected_exceptions_give_the_safe_command_and_the_node_stays_up(tmp_path):
    dom = domain(26)
    cmd = [sys.executable, "-c", FAULTY_CONTROLLER.format(spec="step@3,path@2"), "--ros-args", "-p",
           "mode:=lockstep", *SMALL]
    ctl = procs.start("controller", cmd, env=procs.ros_env(dom), log_dir=tmp_path, timeout_s=120.0)
    probe = Probe(dom)
    try:
        assert wait_for(probe.connected, 30.0), ctl.log_text()
        origin = 100 * NS_PER_S
        probe.publish_path(*straight_path(origin - NS_PER_S, origin + 60 * NS_PER_S, origin_ns=origin))
        probe.publish_clock(origin, subscribers=2)
        time.sleep(0.3)
        levels = []
        for k in range(5):
            t = origin + k * TS
            lockstep_step(probe, t, origin)
            (_c, (level, msg, values)) = probe.answer(t, timeout=10.0)
            levels.append((level, msg, values))
        assert [lv for lv, _m, _v in levels] == [0, 0, 2, 0, 0], [m for _l, m, _v in levels]
        assert "internal error in the control step" in levels[2][1] and "InjectedFault" in levels[2][1]
        assert levels[2][2]["qp_status"] == "none" and int(levels[2][2]["internal_errors"]) == 1
        # the second path decoding raises: an ERROR, the node keeps its previous path and runs on
        probe.publish_path(*straight_path(origin - NS_PER_S + TS, origin + 60 * NS_PER_S, origin_ns=origin))
        st = probe.status_with("internal error in path decoding", level=2, timeout=10.0)
        assert st and int(st[3]["internal_errors"]) == 2, probe.statuses[-3:]
        t = origin + 5 * TS
        lockstep_step(probe, t, origin)
        (_c, (level, msg, _v)) = probe.answer(t, timeout=10.0)
        assert level == 0, msg
        assert ctl.popen.poll() is None
        text = ctl.log_text()
        assert "InjectedFault" in text and "[ERROR]" in text
    finally:
        probe.close()
        code = ctl.stop()
        assert code == 0, ctl.log_text()


@pytest.mark.parametrize("path_durability", ["volatile", "transient_local"])
def test_lockstep_start_with_ordinary_publishers(tmp_path, path_durability):
    """Lock-step start-up with a best-effort odometry publisher and a default-QoS (or latched) path
    publisher that published before the controller matched; the plant-like re-send every 0.3 s."""
    from nav_msgs.msg import Odometry, Path
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    dom = domain(27 + (path_durability == "volatile"))
    probe = Probe(dom)
    dur = DurabilityPolicy.TRANSIENT_LOCAL if path_durability == "transient_local" else DurabilityPolicy.VOLATILE
    ppub = probe.node.create_publisher(Path, "/reference/path", QoSProfile(depth=10, durability=dur))
    opub = probe.node.create_publisher(Odometry, "/vehicle/state",
                                       QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    C = probe.C
    origin = 2_000 * NS_PER_S
    t = np.arange(origin - NS_PER_S, origin + 30 * NS_PER_S, TS, dtype=np.int64)
    x = 10.0 * (t - origin) / NS_PER_S
    path = C.path_msg(t, x, np.zeros_like(x), np.zeros_like(x))
    ppub.publish(path)  # before the controller exists
    ctl = start_node("controller", SMALL + ["-p", "mode:=lockstep"], dom, tmp_path)
    try:
        assert wait_for(lambda: opub.get_subscription_count() >= 1 and ppub.get_subscription_count() >= 1, 30.0)
        probe.publish_clock(origin, subscribers=1)
        if path_durability == "volatile":
            ppub.publish(path)  # a volatile publisher's earlier path is gone: it sends again
        for k in range(5):
            s = origin + k * TS
            probe.publish_clock(s)
            end = time.monotonic() + patient(10.0)
            while time.monotonic() < end and not commands_for(probe, s):
                opub.publish(C.state_msg(s, on_path_state(s, origin)))
                time.sleep(0.3 if k == 0 else 0.05)
            (_c, (level, msg, _v)) = probe.answer(s, timeout=2.0)
            assert level == 0, (k, msg)
    finally:
        probe.close()
        stop_ok(ctl)
