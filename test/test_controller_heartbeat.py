"""The controller's /diagnostics status is a heartbeat (lpv_mpc_controller.status): numbered,
periodic whether or not a command can be computed, and after the first command it tells "alive,
waiting for a new state" from normal operation. The node runs in-process; wall time is moved by
patching the status module's clock."""
import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from av_foundation.msg_math import NS_PER_S  # noqa: E402
from av_foundation.ros import conv as C  # noqa: E402
from lpv_mpc_controller import node as N  # noqa: E402
from lpv_mpc_controller import status as S  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

TS = 50_000_000


class FakeClock:
    def __init__(self, t=1000.0):
        self.t = t

    def __call__(self):
        return self.t


@pytest.fixture
def node():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    n = N.ControllerNode(ctx, None, parameter_overrides=[Parameter("mode", value="lockstep"),
                                                         Parameter("horizon", value=10),
                                                         Parameter("control_horizon", value=10)])
    yield n
    n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def statuses(n):
    out = []
    n.diag_pub.publish = lambda m: out.append(C.diagnostic_values(m)[0])
    return out


def path_raw(t0, t1, origin):
    t = np.arange(t0, t1 + 1, TS, dtype=np.int64)
    x = 10.0 * (t - origin) / NS_PER_S
    return C.encode_path(t, x, np.zeros_like(x), np.zeros_like(x), "map")


def state_msg(t, origin):
    return C.state_msg(t, [10.0, 0, 0, 0, 10.0 * (t - origin) / NS_PER_S, 0])


def test_alive_but_waiting_is_told_from_running(node, monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(S.time, "monotonic", clock)
    out = statuses(node)
    cmds = []
    node.cmd_pub.publish = lambda m: cmds.append(C.stamp_ns(m.header.stamp))
    # before anything: the periodic status says what is missing, numbered
    node.publish_status()
    clock.t += 1.5
    node.on_wall_tick()
    assert len(out) == 2 and all(lvl == S.WARN for lvl, _m, _v in out)
    assert "no command yet: waiting for a state on" in out[1][1] and out[1][2]["waiting_for"]
    assert [v["heartbeat"] for _l, _m, v in out] == ["1", "2"]
    # running: a state, a command
    origin = 50 * NS_PER_S
    node.inputs.on_path(path_raw(origin - NS_PER_S, origin + 4 * NS_PER_S, origin))
    node.inputs.on_first_clock(serialize_message(C.clock_msg(origin)))
    node.on_state(state_msg(origin, origin))
    assert cmds == [origin]
    clock.t += 0.1
    node.publish_status()
    assert out[-1][0] == S.OK and "alive" not in out[-1][1] and out[-1][2]["waiting_for"] == ""
    # no state any more: alive, waiting for a new state; the status keeps coming
    n = len(out)
    for _ in range(3):
        clock.t += 1.0
        node.on_wall_tick()
    assert len(out) >= n + 3
    lvl, msg, values = out[-1]
    assert lvl == S.WARN and msg.startswith("alive, no command for 3.1 s: waiting for a new state")
    assert "is the plant or state source running?" in msg and values["waiting_for"].startswith("a new state")
    assert int(values["heartbeat"]) == len(out)
    # states again: commands again, the status is OK at once
    node.on_state(state_msg(origin + TS, origin))
    assert cmds == [origin, origin + TS]
    clock.t += 0.1
    node.on_wall_tick()
    assert out[-1][0] == S.OK and "alive" not in out[-1][1], out[-3:]


def test_states_that_lead_to_no_command_are_named():
    st = S.Status(logger=None, stall_s=0.5)
    assert st.liveness(0.0) is None  # before the first command: the start-up wait says it
    st.heard_wall = {"command": 10.0, "state": 10.8}
    lvl, msg = st.liveness(11.0)
    assert lvl == S.WARN and "a state it can answer" in msg and "no command for 1.0 s" in msg
    assert st.liveness(10.4) is None
