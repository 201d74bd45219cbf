"""Bad input through a real controller node process over DDS (lock-step, loopback):

- an Odometry with Vx = 1e300 is refused with an ERROR (the MPC never sees it) and the 150 good
  states after it get OK commands equal to an offline ControllerCore fed the same messages,
  and (after a short recovery) to one that never saw it;
- a zero quaternion gives an ERROR naming it; a 24-byte Path claiming 0xFFFFFFFF poses is logged
  and ignored; malformed Odometry bytes (a string length far beyond the message, a truncated
  message) are dropped by rmw's deserializer; the node keeps running and answering.
"""
import dataclasses
import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from test_ros_nodes import NS_PER_S, Probe, domain, on_path_state, start_node, straight_path, wait_for  # noqa: E402

from av_foundation.ros import conv as C  # noqa: E402
from av_foundation.params import default_controller_config  # noqa: E402
from lpv_mpc_controller.core import ControllerCore  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

TS = 50_000_000
GOOD = 150


def test_bad_state_over_dds_is_refused_and_changes_nothing_later(tmp_path):
    dom = domain(7)
    ctl = start_node("controller", ["-p", "mode:=lockstep", "-p", "use_sim_time:=true", "-p", "horizon:=10",
                                    "-p", "control_horizon:=10", "-p", "lockstep_wait:=60.0",
                                    "-p", "odometry_twist:=measured"], dom, tmp_path)
    probe = Probe(dom)
    try:
        assert wait_for(probe.connected, 20.0), ctl.log_text()
        path = straight_path(0, 30 * NS_PER_S, origin_ns=0)
        probe.publish_path(*path)
        # the offline twin: the same configuration, the same messages as the node decodes them
        cfg = default_controller_config()
        # the states below have Vy = yaw rate = 0 exactly: taken as measured (odometry_twist auto
        # would complete them from the MPC's own prediction, a history of its own)
        cfg = cfg.replace(mpc=dataclasses.replace(cfg.mpc, horizon=10, control_horizon=10),
                          odometry_twist="measured")
        twin, clean = ControllerCore(cfg), ControllerCore(cfg)
        wp = C.waypoints_from_path(C.path_msg(*path))
        sent = []

        def send(k, x=None, msg=None):
            t = k * TS
            m = msg if msg is not None else C.state_msg(t, x if x is not None else wobble(k, t))
            probe.publish_clock(t)  # lock-step: the controller holds states ahead of its clock
            probe.state_pub.publish(m)
            sent.append((t, C.state_from_msg(m)[1]))
            return probe.answer(t, timeout=10.0)

        def wobble(k, t):  # on the path with a small lateral wobble, so the MPC has work to do
            x = on_path_state(t, 0)
            x[5] = 0.3 * math.sin(0.2 * k)
            return x

        for k in range(1, 21):
            send(k)
        bad = wobble(21, 21 * TS)
        bad[0] = 1e300
        (_, u_bad, _), (level, msg, values) = send(21, x=bad)
        assert level == 2 and "domain_vx_max" in msg and values["qp_status"] == "none", msg
        assert all(math.isfinite(v) for v in u_bad)
        got = [send(k) for k in range(22, 22 + GOOD)]
        assert ctl.popen.poll() is None, ctl.log_text()
        levels = [d[0] for _c, d in got]
        assert levels == [0] * GOOD, [d[1] for _c, d in got if d[0] != 0][:3]
        ours = [twin.compute(t, x, wp).u for t, x in sent]
        node_u = [np.array(c[1]) for c, _d in got]
        assert np.max(np.abs(np.array(node_u) - np.array(ours[21:]))) < 1e-9
        # against a core that never got the bad state: the same after a bounded recovery, to the
        # solver's tolerance (eps 1e-5: two warm starts stop at different iterates within it)
        never = [clean.compute(t, x, wp).u for t, x in sent if t != 21 * TS]
        diff = np.max(np.abs(np.array(node_u) - np.array(never[20:])), axis=1)
        assert diff[0] <= cfg.constraints.daccel_max + 1e-9 and np.all(diff[30:] < 1e-4), diff[25:35]
    finally:
        probe.close()
        code = ctl.stop()
    assert code == 0 and "Traceback" not in ctl.log_text(), ctl.log_text()


def test_zero_quaternion_and_a_huge_path_count_over_dds(tmp_path):
    dom = domain(8)
    ctl = start_node("controller", ["-p", "mode:=lockstep", "-p", "use_sim_time:=true", "-p", "horizon:=10",
                                    "-p", "control_horizon:=10", "-p", "lockstep_wait:=60.0"], dom, tmp_path)
    probe = Probe(dom)
    try:
        assert wait_for(probe.connected, 20.0), ctl.log_text()
        probe.publish_path(*straight_path(0, 30 * NS_PER_S, origin_ns=0))
        t = 1 * TS
        probe.publish_clock(t)
        probe.publish_state(t, on_path_state(t, 0))
        assert probe.answer(t, timeout=10.0)[1][0] == 0
        # a zero orientation quaternion
        t = 2 * TS
        probe.publish_clock(t)
        m = C.state_msg(t, on_path_state(t, 0))
        q = m.pose.pose.orientation
        q.x = q.y = q.z = q.w = 0.0
        probe.state_pub.publish(m)
        (_s, u, _n), (level, msg, _v) = probe.answer(t, timeout=10.0)
        assert level == 2 and "quaternion" in msg and all(math.isfinite(v) for v in u), msg
        # the 24-byte Path: pose count 0xFFFFFFFF
        raw = b"\x00\x01\x00\x00" + bytes(8) + (1).to_bytes(4, "little") + b"\x00" + bytes(3) + \
            (0xFFFFFFFF).to_bytes(4, "little")
        probe.path_pub.publish(raw)
        assert wait_for(lambda: "claims 4294967295 poses" in ctl.log_text(), 10.0), ctl.log_text()
        assert ctl.popen.poll() is None, ctl.log_text()
        # a malformed Odometry (a string length far beyond the bytes present; truncated)
        good = bytearray(__import__("rclpy.serialization", fromlist=["x"]).serialize_message(
            C.state_msg(3 * TS, on_path_state(3 * TS, 0))))
        good[12:16] = (0xFFFFFFFF).to_bytes(4, "little")  # header.frame_id length (after the stamp)
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        seen = []  # a raw listener confirms the bad bytes really went over DDS
        probe.node.create_subscription(Odometry, C.STATE, seen.append,
                                       QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        assert wait_for(lambda: probe.state_pub.get_subscription_count() >= 2, 10.0)
        probe.state_pub.publish(bytes(good))
        probe.state_pub.publish(bytes(good[:30]))
        assert wait_for(lambda: sum(1 for b in seen if bytes(b)[12:16] == b"\xff" * 4) >= 2, 10.0), seen
        assert ctl.popen.poll() is None, ctl.log_text()
        # still answering (with the previous, good path)
        t = 4 * TS  # a new stamp (the bad messages carried 3 TS)
        probe.publish_clock(t)
        probe.publish_state(t, on_path_state(t, 0))
        (_c, (level, msg, _v)) = probe.answer(t, timeout=10.0)
        assert level == 0, msg
    finally:
        probe.close()
        code = ctl.stop()
    assert code == 0 and "Traceback" not in ctl.log_text() and "MemoryError" not in ctl.log_text(), ctl.log_text()
