"""The ``controller`` node: :class:`lpv_mpc_controller.core.ControllerCore` on ROS 2.

Subscribes ``/vehicle/state`` (nav_msgs/Odometry) and ``/reference/path`` (nav_msgs/Path);
publishes ``/control/command`` (sensor_msgs/JointState, stamped with the state it answers),
``/controller/predicted_path`` (the MPC's predicted horizon, pose i stamped t + i Ts) and
``/diagnostics`` (level and message of each step; solve / step times, QP iterations, active
constraints, fallback / safe counts, QP failures, deadline misses, state-to-command latency).

Modes (parameter ``mode``, read-only):
- ``lockstep``: one step per state (simulated time): the command for the state stamped t_k is
  computed as soon as that state AND a reference window covering [t_k, t_k + (Np+1) Ts] are
  there; otherwise the node waits (at most ``lockstep_wait`` wall seconds, then the core's
  safe command). A repeated state (the plant re-sending) gets the same command again.
- ``realtime``: a timer at 1/Ts computes from the latest state and path; a step that ends after
  its period is a deadline miss; a state older than ``state_timeout`` gets the safe command.

All parameters of config/controller.yaml are declared with their ranges; ``q_diag`` and
``r_diag`` can be changed at run time (validated by params.Weights), the rest is read-only.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np

from lpv_mpc_av.msg_math import NS_PER_S
from lpv_mpc_av.ros_params import (Spec, controller_config, controller_specs, declare, node_main,
                                   weights_callback)
from lpv_mpc_controller.core import ERROR, OK, WARN, ControllerCore

NODE_NAME = "controller"
MODES = ("lockstep", "realtime")
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR"}


def node_specs() -> list[Spec]:
    return [
        Spec("mode", "lockstep", "lockstep (one step per state, simulated time) | realtime (timer at 1/ts)",
             read_only=True, choices=MODES),
        Spec("state_timeout", 0.5, "a state older than this [s, node clock] gets the safe command", 1e-3, 3600.0),
        Spec("lockstep_wait", 5.0, "lockstep: wall seconds to wait for a reference covering the horizon "
             "before answering with the safe command", 0.01, 3600.0),
        Spec("safe_decel", -1.0, "acceleration the safe command ramps to [m/s^2]", -20.0, 0.0, True),
        Spec("publish_prediction", True, "publish /controller/predicted_path"),
        Spec("summary_json", "", "write the run's diagnostic counters here on shutdown ('' = no)", read_only=True),
        Spec("frame_id", "map", "frame of the predicted path", read_only=True),
    ]


def specs() -> list[Spec]:
    return controller_specs() + node_specs()


def warm_up(cfg) -> None:
    """A few steps of a throw-away core on a straight line, so the first real step does not pay
    for first-call costs (imports, OSQP set-up paths): they would count as deadline misses."""
    from reference_publisher.sampling import Waypoints
    core = ControllerCore(cfg)
    ts_ns = cfg.mpc.ts_ns
    n = cfg.mpc.horizon + 8
    t = np.arange(n, dtype=np.int64) * ts_ns
    v = 10.0
    wp = Waypoints(t_ns=t, x=v * t / NS_PER_S, y=np.zeros(n), yaw=np.zeros(n))
    for k in range(3):
        core.compute(k * ts_ns, np.array([v, 0.0, 0.0, 0.0, v * k * ts_ns / NS_PER_S, 0.0]), wp)


def make_node(context, stop):
    import rclpy.node
    from nav_msgs.msg import Odometry, Path
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.clock import Clock, ClockType
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from lpv_mpc_av import ros_conv as C

    class ControllerNode(rclpy.node.Node):
        def __init__(self):
            super().__init__(NODE_NAME, context=context)
            self.exit_code = None
            v = declare(self, specs())
            self.cfg = controller_config({k: v[k] for k in v if k not in {s.name for s in node_specs()}})
            self.mode = v["mode"]
            warm_up(self.cfg)
            self.core = ControllerCore(self.cfg, safe_decel=v["safe_decel"], realtime=self.mode == "realtime")
            self.weights = self.cfg.weights
            self.add_on_set_parameters_callback(weights_callback(self, lambda: self.weights, self.set_weights))
            s = self.cfg.mpc
            self.ts_ns = s.ts_ns
            self.cover_ns = (s.horizon + 1) * s.ts_ns
            self.summary_path = v["summary_json"]
            if self.mode == "lockstep" and not self.get_parameter("use_sim_time").value:
                self.get_logger().warning("lockstep runs on the plant's /clock: setting use_sim_time")
                self.set_parameters([Parameter("use_sim_time", value=True)])
            reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.cmd_pub = self.create_publisher(JointState, C.COMMAND, reliable)
            self.pred_pub = self.create_publisher(Path, C.PREDICTED, reliable)
            self.diag_pub = self.create_publisher(DiagnosticArray, C.DIAGNOSTICS, reliable)
            self.create_subscription(Odometry, C.STATE, self.on_state, reliable)
            self.create_subscription(Path, C.REFERENCE, self.on_path, latched, raw=True)
            self.frame_id = v["frame_id"]
            self.steady = Clock(clock_type=ClockType.STEADY_TIME)
            # state
            self.waypoints = None
            self.pending = None          # lockstep: (t_ns, x, t_receive) waiting for a reference
            self.latest = None           # realtime: latest (t_ns, x, t_receive)
            self.last_used = None        # stamp of the latest state a command answered
            self.last_cmd = None
            # counters (published in /diagnostics and the summary)
            self.n = {"steps": 0, "ok": 0, "warn": 0, "error": 0, "safe": 0, "fallback": 0, "qp_failures": 0,
                      "deadline_misses": 0, "resent": 0, "waits": 0, "wait_timeouts": 0, "bad_paths": 0,
                      "weight_changes": 0, "no_new_state": 0}
            self.latency_max_ms = 0.0
            self.step_ms_max = 0.0
            self.solve_ms_sum = 0.0
            self.tick0 = None
            self.tick_n = 0
            if self.mode == "realtime":
                self.create_timer(s.ts, self.on_tick)
            else:
                self.create_timer(0.1, self.check_wait, clock=self.steady)
            self.get_logger().info(
                f"{self.cfg.formulation} ({self.mode}): Ts = {s.ts:g} s, Np = {s.horizon}, Nc = "
                f"{s.control_horizon}, q = {list(self.weights.q)}, r = {list(self.weights.r)}")

        def set_weights(self, w):
            self.core.set_weights(w)
            self.weights = w
            self.n["weight_changes"] += 1

        # -------------------------------------------------------------- inputs
        def on_state(self, msg):
            t_recv = time.perf_counter()
            t_ns, x = C.state_from_msg(msg)
            if self.mode == "realtime":
                self.latest = (t_ns, x, t_recv)
                return
            if self.last_used is not None and t_ns == self.last_used and self.last_cmd is not None:
                self.n["resent"] += 1
                self.cmd_pub.publish(self.last_cmd)  # the plant re-sent: same answer
                return
            self.pending = (t_ns, x, t_recv)
            if not self.try_lockstep():
                self.n["waits"] += 1

        def on_path(self, raw: bytes):
            try:
                self.waypoints = C.decode_path(raw)
            except C.ConversionError as exc:
                self.n["bad_paths"] += 1
                self.get_logger().error(f"ignored reference path: {exc}", throttle_duration_sec=1.0)
                return
            if self.mode == "lockstep" and self.pending is not None:
                self.try_lockstep()

        def covers(self, wp, t_ns) -> bool:
            if wp is None or len(wp) < 2:
                return False
            return int(wp.t_ns[0]) <= t_ns and int(wp.t_ns[-1]) >= t_ns + self.cover_ns

        def try_lockstep(self, force: bool = False) -> bool:
            t_ns, x, t_recv = self.pending
            if not force and not self.covers(self.waypoints, t_ns):
                return False
            self.pending = None
            self.step(t_ns, x, t_recv)
            return True

        def check_wait(self):
            if self.pending is not None and time.perf_counter() - self.pending[2] > \
                    self.get_parameter("lockstep_wait").value:
                self.n["wait_timeouts"] += 1
                self.get_logger().error("no reference window covering the horizon within "
                                        f"{self.get_parameter('lockstep_wait').value:g} s: safe command")
                self.try_lockstep(force=True)

        def on_tick(self):
            now = time.perf_counter()
            period = self.ts_ns / NS_PER_S
            if self.tick0 is None:
                self.tick0 = now
                self.tick_n = 0
            else:
                self.tick_n += 1
                # ticks that never ran (the previous step overran by more than a period)
                while now > self.tick0 + (self.tick_n + 1) * period:
                    self.tick_n += 1
                    self.n["deadline_misses"] += 1
            if self.latest is None:
                return
            t_ns, x, t_recv = self.latest
            if t_ns == self.last_used:  # no new state since the last step: hold, unless it went stale
                age = (self.get_clock().now().nanoseconds - t_ns) / NS_PER_S
                if age <= self.get_parameter("state_timeout").value:
                    self.n["no_new_state"] += 1
                    return
            self.step(t_ns, x, t_recv, deadline=self.tick0 + (self.tick_n + 1) * period)

        # -------------------------------------------------------------- the step
        def step(self, t_ns, x, t_recv, deadline=None):
            t_start = time.perf_counter()
            now_ns = self.get_clock().now().nanoseconds
            timeout = self.get_parameter("state_timeout").value
            age = (now_ns - t_ns) / NS_PER_S
            if self.waypoints is not None and len(self.waypoints) < 2:
                self.n["bad_paths"] += 1
            if age > timeout:
                cmd = self.core.safe_command(f"state is {age:.3f} s old (stamp {t_ns / NS_PER_S:.3f} s, "
                                             f"timeout {timeout:g} s)")
            else:
                cmd = self.core.compute(t_ns, x, self.waypoints)
            u = np.asarray(cmd.u, dtype=float)
            if u.shape != (2,) or not np.all(np.isfinite(u)):  # never a NaN on the wire
                cmd = self.core.safe_command(f"controller produced a non-finite command {u}")
                u = cmd.u
            msg = C.command_msg(t_ns, u)
            self.cmd_pub.publish(msg)
            t_end = time.perf_counter()
            pub_ns = self.get_clock().now().nanoseconds
            self.last_cmd, self.last_used = msg, t_ns
            res = cmd.result
            # the predicted path is built only when someone listens (the recorder does, RViz would)
            if res is not None and self.get_parameter("publish_prediction").value and \
                    self.pred_pub.get_subscription_count() > 0:
                tp = t_ns + np.arange(res.x_pred.shape[0], dtype=np.int64) * self.ts_ns
                self.pred_pub.publish(C.encode_path(tp, res.x_pred[:, 4], res.x_pred[:, 5], res.x_pred[:, 2],
                                                    self.frame_id, header_ns=t_ns))
            # counters
            n = self.n
            n["steps"] += 1
            n[{OK: "ok", WARN: "warn"}.get(cmd.level, "error")] += 1
            if cmd.safe:
                n["safe"] += 1
            if res is not None and not res.solved:
                n["fallback"] += 1
            n["qp_failures"] = self.core.mpc.qp_failures  # the MPC's running count
            node_ms = (t_end - t_start) * 1e3
            missed = deadline is not None and t_end > deadline
            if missed:
                n["deadline_misses"] += 1
            latency_ms = (pub_ns - t_ns) / 1e6
            receive_ms = (t_end - t_recv) * 1e3
            if age <= timeout:  # a stale state is reported as such, not as latency
                self.latency_max_ms = max(self.latency_max_ms, latency_ms)
            self.step_ms_max = max(self.step_ms_max, node_ms)
            if res is not None:
                self.solve_ms_sum += res.qp_solve_s * 1e3
            values = {
                "stamp_s": t_ns / NS_PER_S, "state_stamp_ns": int(t_ns), "mode": self.mode,
                "formulation": self.cfg.formulation,
                "solve_ms": res.qp_solve_s * 1e3 if res else 0.0,
                "mpc_step_ms": res.step_s * 1e3 if res else 0.0,
                "step_ms": node_ms, "step_ms_max": self.step_ms_max,
                "qp_iterations": res.qp_iterations if res else 0,
                "qp_status": res.status if res else "none",
            }
            if res is not None:
                values.update({f"active_{k}": val for k, val in res.active.items()})
            values.update({
                "safe_count": n["safe"], "fallback_count": n["fallback"], "qp_failures": n["qp_failures"],
                "deadline_misses": n["deadline_misses"], "deadline_missed": missed,
                "latency_ms": latency_ms, "latency_max_ms": self.latency_max_ms,
                "receive_to_command_ms": receive_ms,
                "steps": n["steps"], "warn_count": n["warn"], "error_count": n["error"],
            })
            self.diag_pub.publish(C.diagnostic_array(pub_ns, NODE_NAME, cmd.level, cmd.message, values))
            if cmd.level != OK:
                self.get_logger().warning(f"t = {t_ns / NS_PER_S:.3f} s {LEVEL_NAMES.get(cmd.level)}: {cmd.message}",
                                          throttle_duration_sec=1.0)

        def summary(self) -> dict:
            out = dict(self.n)
            out.update({"latency_max_ms": self.latency_max_ms, "step_ms_max": self.step_ms_max,
                        "solve_ms_mean": self.solve_ms_sum / max(1, self.n["steps"]),
                        "mode": self.mode, "formulation": self.cfg.formulation,
                        "q_diag": list(self.weights.q), "r_diag": list(self.weights.r)})
            return out

        def close(self):
            s = self.summary()
            self.get_logger().info(
                f"{s['steps']} steps: {s['ok']} ok, {s['warn']} warn, {s['error']} error, {s['safe']} safe, "
                f"{s['qp_failures']} QP failures, {s['deadline_misses']} deadline misses, "
                f"max step {s['step_ms_max']:.2f} ms")
            if self.summary_path:
                p = pathlib.Path(self.summary_path)
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_text(json.dumps(s, indent=1))

    return ControllerNode()


def main(argv=None) -> int:
    return node_main(NODE_NAME, __doc__, specs(), make_node, argv)


if __name__ == "__main__":
    sys.exit(main())
