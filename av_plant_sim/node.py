"""The ``plant`` node: the simulated vehicle (:func:`av_plant_sim.plants.make_plant`) on ROS 2.

``plant_model`` (linear, pacejka, cr-st, cr-std, cr-mb) and ``plant_params`` (a YAML file, a
CommonRoad set or a Pacejka surface) choose the plant, as ``--plant`` / ``--plant-params`` do for
``lpv-mpc sim``; the state published is our state at the centre of gravity (docs/plants.md).

Publishes ``/vehicle/state`` (nav_msgs/Odometry) and, in lock-step, ``/clock``; subscribes
``/control/command`` (sensor_msgs/JointState, or the ``command_type``'s message: docs/commands.md).
Two modes (parameter ``mode``):

- ``lockstep`` (default): the plant owns simulated time. It publishes /clock and the state for
  t_k, waits for the command stamped t_k, integrates one control period ``ts`` and publishes
  t_k+1. It starts once the controller is there (a /vehicle/state subscriber and a
  /control/command publisher), re-sends the current state if no command came within
  ``resend_period`` wall seconds, and exits 0 after ``duration`` (default: the scenario's).
  The trajectory equals :func:`lpv_mpc_av.sim.simulate` of the same scenario and controller.
- ``realtime``: wall-clock timers; integrates at ``integration_rate`` with the latest command
  held and publishes at ``publish_rate``; exits 0 after ``duration`` wall seconds.

``trajectory_csv`` (optional) receives t_ns, the six states and the applied input, as exact
decimal floats, and an ``# aborted: ...`` line when the run stopped early.
"""
from __future__ import annotations

import math
import pathlib
import sys
import time

from av_plant_sim.plants import make_plant
from av_plant_sim.vehicle import PlantDomainError
from lpv_mpc_av import params as P
from lpv_mpc_av.commands import command_reader, command_type_spec
from lpv_mpc_av.msg_math import NS_PER_S
from lpv_mpc_av.sim import DEFAULT_SUBSTEPS
from lpv_mpc_av.ros_params import EXIT_OK, ConfigError, Spec, declare, node_main, vehicle_specs
from reference_publisher.references import ReferenceError, make_reference

NODE_NAME = "plant"
MODES = ("lockstep", "realtime")
DEFAULT_SCENARIO = "u_shape"
CSV_HEADER = "t_ns,Vx,Vy,psi,psidot,X,Y,delta,a"


def specs() -> list[Spec]:
    s = vehicle_specs(read_only=True)
    s += [
        Spec("substeps", DEFAULT_SUBSTEPS, "RK4 substeps per integration step", 1, 1000, True),
        Spec("plant_model", "linear", "the simulated vehicle: " + " | ".join(P.PLANT_MODELS) + " (docs/plants.md)",
             read_only=True, choices=P.PLANT_MODELS),
        Spec("plant_params", "", "plant options: a YAML file, a CommonRoad set 1|2|3 or a Pacejka surface "
             "dry|wet|snow|ice ('' = config/plants/<plant_model>.yaml)", read_only=True),
        Spec("mode", "lockstep", "lockstep (simulated time, /clock) | realtime (wall clock)", read_only=True,
             choices=MODES),
        Spec("scenario", DEFAULT_SCENARIO, "scenario (ramp, parabola, u_shape, lane_change) or a path CSV: "
             "gives the initial state and the default duration", read_only=True),
        Spec("speed", 0.0, "path speed [m/s] for an untimed CSV path (0 = none)", 0.0, 200.0, True),
        Spec("initial_state", [0.0], "initial [Vx, Vy, psi, psidot, X, Y]; [0.0] = the scenario start",
             read_only=True),
        Spec("duration", 0.0, "run length [s] (simulated in lockstep, wall in realtime); 0 = the scenario's",
             0.0, 1e6, True),
        Spec("ts", 0.05, "lockstep control period [s] (must equal the controller's ts)", *P.MPC_RANGES["ts"][:2],
             True),
        Spec("integration_rate", 200.0, "realtime integration rate [Hz]", 1.0, 10000.0, True),
        Spec("publish_rate", 100.0, "realtime state publishing rate [Hz]", 1.0, 10000.0, True),
        Spec("start_time_ns", 0, "time [ns] of the scenario start on the node clock; 0 = 0 in lockstep, "
             "the node's start in realtime", read_only=True),
        Spec("trajectory_csv", "", "write the trajectory (t_ns, states, inputs) here at the end ('' = no)",
             read_only=True),
        Spec("abort_error_m", 100.0, "stop the run when more than this from the reference (0 = never), "
             "as lpv_mpc_av.sim.simulate does", 0.0, 1e9, True),
        Spec("resend_period", 0.5, "lockstep: re-send the state after this many wall seconds without a "
             "command", 0.01, 60.0),
        Spec("min_subscribers", 1, "lockstep: /vehicle/state subscribers to wait for before starting",
             0, 100, True),
        Spec("start_delay", 0.0, "lockstep: wall seconds to wait once the subscribers are there", 0.0, 600.0,
             True),
        Spec("frame_id", "map", "frame of the pose", read_only=True),
        Spec("child_frame_id", "base_link", "frame of the twist", read_only=True),
        command_type_spec(),
    ]
    return s


def format_row(t_ns: int, x, u) -> str:
    return ",".join([str(int(t_ns))] + [repr(float(v)) for v in x] + [repr(float(v)) for v in u])


def write_trajectory(path, rows, aborted: str = "", info: dict | None = None) -> None:
    """rows: (t_ns, x (6,), u (2,)); the last state has u = (nan, nan). ``info`` and ``aborted``
    become ``# key: value`` lines at the end."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        f.write(CSV_HEADER + "\n")
        for t_ns, x, u in rows:
            f.write(format_row(t_ns, x, u) + "\n")
        for k, val in (info or {}).items():
            f.write(f"# {k}: {val}\n")
        if aborted:
            f.write(f"# aborted: {aborted}\n")
    tmp.replace(path)


def trajectory_info(path) -> dict:
    """The ``# key: value`` lines of a trajectory CSV (aborted, loop_wall_s, resends), as strings."""
    out = {}
    for line in pathlib.Path(path).read_text().splitlines():
        if line.startswith("# ") and ":" in line:
            k, val = line[2:].split(":", 1)
            out[k.strip()] = val.strip()
    return out


def read_trajectory(path):
    """(t_ns int64 (N,), states (N, 6), inputs (N-1, 2), aborted str) of a trajectory CSV."""
    import numpy as np
    t, xs, us, aborted = [], [], [], ""
    for line in pathlib.Path(path).read_text().splitlines()[1:]:
        if line.startswith("# aborted:"):
            aborted = line.split(":", 1)[1].strip()
            continue
        if not line or line.startswith("#"):
            continue
        parts = line.split(",")
        t.append(int(parts[0]))
        xs.append([float(v) for v in parts[1:7]])
        us.append([float(v) for v in parts[7:9]])
    return (np.array(t, dtype=np.int64), np.array(xs, dtype=float).reshape(-1, 6),
            np.array(us[:-1], dtype=float).reshape(-1, 2), aborted)


def make_node(context, stop):
    import rclpy.node
    from rclpy.clock import Clock, ClockType
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock as ClockMsg

    from lpv_mpc_av import ros_conv as C

    class PlantNode(rclpy.node.Node):
        def __init__(self):
            super().__init__(NODE_NAME, context=context)
            self.exit_code = None
            v = declare(self, specs())
            try:
                self.vehicle = P.VehicleParams(**{k: v[k] for k in P.VEHICLE_KEYS})
            except P.ParameterError as exc:
                raise ConfigError(str(exc)) from None
            try:
                self.reference = make_reference(v["scenario"], speed=v["speed"] or None)
            except ReferenceError as exc:
                raise ConfigError(str(exc)) from None
            x0 = v["initial_state"]
            if x0 == [0.0] or not x0:
                x0 = [float(e) for e in self.reference.initial_state()]
            elif len(x0) != 6 or not all(math.isfinite(e) for e in x0):
                raise ConfigError(f"initial_state needs 6 finite values [Vx, Vy, psi, psidot, X, Y], got {x0}")
            try:
                self.plant_cfg = P.plant_config(v["plant_model"], v["plant_params"] or None)
            except P.ParameterError as exc:
                raise ConfigError(str(exc)) from None
            try:
                self.plant = make_plant(self.plant_cfg, self.vehicle, x0, substeps=v["substeps"])
            except (PlantDomainError, ValueError) as exc:
                raise ConfigError(f"initial_state: {exc}") from None
            self.mode = v["mode"]
            self.duration = float(v["duration"] or self.reference.sim_time)
            try:
                self.ts_ns = P.MPCSettings(ts=v["ts"]).ts_ns
            except P.ParameterError as exc:
                raise ConfigError(str(exc)) from None
            self.ts = self.ts_ns / NS_PER_S
            self.csv = v["trajectory_csv"]
            self.abort_error_m = v["abort_error_m"]
            self.frame_id, self.child_frame_id = v["frame_id"], v["child_frame_id"]
            self.rows = []
            self.aborted = ""
            self.u_hold = (0.0, self.vehicle.mu * self.vehicle.g)
            self.state_buf = Odometry()
            reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            self.state_pub = self.create_publisher(Odometry, C.STATE, reliable)
            cmd_type, self.read_command = command_reader(v["command_type"], self.vehicle)
            self.create_subscription(cmd_type, C.COMMAND, self.on_command, reliable)
            self.steady = Clock(clock_type=ClockType.STEADY_TIME)
            self.bad_commands = 0
            if self.mode == "lockstep":
                if self.get_parameter("use_sim_time").value:
                    self.get_logger().warning("use_sim_time is true, but in lockstep the plant owns /clock: "
                                              "its stamps come from its own step counter")
                self.clock_pub = self.create_publisher(ClockMsg, C.CLOCK, QoSProfile(
                    depth=1, reliability=ReliabilityPolicy.RELIABLE))
                self.origin_ns = int(v["start_time_ns"])
                self.steps = int(round(self.duration * NS_PER_S / self.ts_ns))
                self.k = 0
                self.waiting = False
                self.started = False
                self.min_subscribers = v["min_subscribers"]
                self.start_delay = v["start_delay"]
                self.ready_since = None
                self.last_pub = 0.0
                self.resends = 0
                self.t_wall0 = None
                self.create_timer(0.02, self.lockstep_tick, clock=self.steady)
                self.get_logger().info(
                    f"lockstep: {self.plant_cfg.label()}, {self.reference.name}, {self.steps} steps of {self.ts:g} s "
                    f"({self.duration:g} s), x0 = {[round(e, 4) for e in self.plant.x]}")
            else:
                now = self.get_clock().now().nanoseconds
                self.origin_ns = int(v["start_time_ns"]) or now
                self.t_state_ns = self.origin_ns
                self.t_wall0 = time.monotonic() + max(0.0, (self.origin_ns - now) / NS_PER_S)
                self.create_timer(1.0 / v["integration_rate"], self.integrate)
                self.create_timer(1.0 / v["publish_rate"], self.publish_realtime)
                self.get_logger().info(
                    f"realtime: {self.reference.name}, {self.duration:g} s from t = {self.origin_ns / NS_PER_S:.3f} s,"
                    f" integrating at {v['integration_rate']:g} Hz, publishing at {v['publish_rate']:g} Hz")
            self.Duration = Duration

        # -------------------------------------------------------------- lockstep
        def t_k(self) -> int:
            return self.origin_ns + self.k * self.ts_ns

        def publish_step(self):
            t = self.t_k()
            # the state first: the controller answers it (its clock only serves the staleness check)
            self.state_pub.publish(C.state_msg(t, self.plant.x, self.frame_id, self.child_frame_id, self.state_buf))
            self.clock_pub.publish(C.clock_msg(t))
            self.last_pub = time.monotonic()
            self.waiting = True

        def lockstep_tick(self):
            if self.exit_code is not None:
                return
            if not self.started:
                ready = (self.state_pub.get_subscription_count() >= self.min_subscribers
                         and self.count_publishers(C.COMMAND) >= 1)
                if not ready:
                    self.ready_since = None
                    return
                if self.ready_since is None:
                    self.ready_since = time.monotonic()
                if time.monotonic() - self.ready_since < self.start_delay:
                    return
                self.started = True
                self.t_wall0 = time.monotonic()
                self.get_logger().info("controller found: starting")
                if self.steps == 0:
                    self.finish()
                    return
                self.publish_step()
                return
            if self.waiting and time.monotonic() - self.last_pub > self.resend_period():
                self.resends += 1
                self.publish_step()

        def resend_period(self) -> float:
            return self.get_parameter("resend_period").value

        def on_command(self, msg):
            try:
                t_ns, u = self.read_command(msg, self.plant.x)
            except C.ConversionError as exc:
                self.bad_commands += 1
                self.get_logger().warning(f"ignored command: {exc}", throttle_duration_sec=1.0)
                return
            if self.mode == "realtime":
                self.u_hold = (float(u[0]), float(u[1]))
                return
            if not (self.started and self.waiting) or t_ns != self.t_k():
                return  # a duplicate or a stale command
            self.waiting = False
            self.advance(u)

        def advance(self, u):
            k = self.k
            x = self.plant.x
            self.rows.append((self.t_k(), x, (float(u[0]), float(u[1]))))
            try:
                self.plant.step(u, self.ts)
            except PlantDomainError as exc:
                self.aborted = f"plant left its domain at t = {(k + 1) * self.ts:.2f} s: {exc}"
                self.get_logger().error(self.aborted)
                self.finish()
                return
            self.k = k + 1
            if self.abort_error_m and k % 20 == 0:
                ref = self.reference.sample([(k + 1) * self.ts])
                x = self.plant.x
                if math.hypot(x[4] - ref.x[0], x[5] - ref.y[0]) > self.abort_error_m:
                    self.aborted = (f"diverged: more than {self.abort_error_m} m from the reference at "
                                    f"t = {(k + 1) * self.ts:.2f} s")
                    self.get_logger().error(self.aborted)
            if self.k >= self.steps or self.aborted:
                self.finish()
                return
            self.publish_step()

        def finish(self):
            t = self.t_k() if self.mode == "lockstep" else self.t_state_ns
            if self.mode == "lockstep":
                self.rows.append((t, self.plant.x, (math.nan, math.nan)))
            self.state_pub.publish(C.state_msg(t, self.plant.x, self.frame_id, self.child_frame_id, self.state_buf))
            if self.mode == "lockstep":
                self.clock_pub.publish(C.clock_msg(t))
            self.waiting = False
            wall = time.monotonic() - (self.t_wall0 or time.monotonic())
            sim = (t - self.origin_ns) / NS_PER_S
            if self.csv:
                write_trajectory(self.csv, self.rows, self.aborted, info={"loop_wall_s": wall, "resends": getattr(
                    self, "resends", 0)})
            try:  # the last state is already delivered (shared memory); give acks a moment
                self.state_pub.wait_for_all_acked(self.Duration(seconds=0.3))
            except Exception:  # noqa: BLE001 - best effort before exiting
                pass
            extra = f", {sim / wall:.1f}x real time" if self.mode == "lockstep" and wall > 0 else ""
            self.get_logger().info(
                f"run over at t = {sim:.3f} s ({len(self.rows) - 1} steps, {wall:.2f} s wall{extra}"
                + (f", {self.resends} states re-sent" if self.mode == "lockstep" else "") + ")"
                + (f"; aborted: {self.aborted}" if self.aborted else "")
                + (f"; trajectory in {self.csv}" if self.csv else ""))
            self.exit_code = EXIT_OK

        # -------------------------------------------------------------- realtime
        def integrate(self):
            if self.exit_code is not None or self.aborted:
                return
            now = self.get_clock().now().nanoseconds
            if now <= self.t_state_ns:
                return
            try:
                self.plant.step(self.u_hold, (now - self.t_state_ns) / NS_PER_S)
            except PlantDomainError as exc:
                self.aborted = f"plant left its domain at t = {(now - self.origin_ns) / NS_PER_S:.2f} s: {exc}"
                self.get_logger().error(self.aborted)
                self.finish()
                return
            self.t_state_ns = now
            if now - self.origin_ns >= self.duration * NS_PER_S:
                self.finish()

        def publish_realtime(self):
            if self.exit_code is not None or self.get_clock().now().nanoseconds < self.origin_ns:
                return
            t = self.t_state_ns
            if self.rows and self.rows[-1][0] == t:
                return
            self.rows.append((t, self.plant.x, self.u_hold))
            self.state_pub.publish(C.state_msg(t, self.plant.x, self.frame_id, self.child_frame_id, self.state_buf))

        def close(self):
            if self.exit_code is None and self.csv:
                rows = list(self.rows)
                if self.mode == "lockstep":
                    rows.append((self.t_k(), self.plant.x, (math.nan, math.nan)))
                write_trajectory(self.csv, rows, self.aborted or "stopped by a signal")

    return PlantNode()


def main(argv=None) -> int:
    return node_main(NODE_NAME, __doc__, specs(), make_node, argv)


if __name__ == "__main__":
    sys.exit(main())
