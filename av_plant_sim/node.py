"""The ``plant`` node: the simulated vehicle (:func:`av_plant_sim.plants.make_plant`) on ROS 2.

``plant_model`` (linear, pacejka, cr-st, cr-std, cr-mb) and ``plant_params`` (a YAML file, a
CommonRoad set or a Pacejka surface) choose the plant, as ``--plant`` / ``--plant-params`` do for
``lpv-mpc sim``; the state published is our state at the centre of gravity (docs/plants.md).

Publishes ``vehicle/state`` (nav_msgs/Odometry), ``vehicle/start`` (std_msgs/Header, latched:
the run's time origin) and, in lock-step, ``/clock``; subscribes ``control/command``
(sensor_msgs/JointState, or the ``command_type``'s message: docs/commands.md). Topic names are relative: ``--ros-args -r __ns:=/car1`` moves them.

**Shared start.** The plant holds the vehicle at its initial state and publishes it until the
first command arrives; only then it fixes the run's time origin t0, publishes ``vehicle/start``
(stamp = t0) and integrates. ``duration`` counts from t0, so a slow start-up (numba compiling,
DDS discovery) loses no step of the scenario. While it waits it says so in its log.

Two modes (parameter ``mode``), each a timing policy of its own:

- ``realtime`` (default, :mod:`av_plant_sim.realtime`): the node clock. Before the first command the
  held initial state is published at ``publish_rate``, stamped with the current time, once
  ``vehicle/start`` has had ``min_subscribers`` vehicle/state subscribers (the controller; and the
  recorder: ``lpv-mpc run --bag`` sets 2) and ``start_subscribers`` subscribers (the reference
  node) for ``start_settle`` seconds (DDS discovery is not symmetric: so the reference hears t0 at
  once, and no controller answers a held vehicle for long); t0 is the first command's arrival.
  Then it integrates at ``integration_rate`` with the latest command held, publishes at
  ``publish_rate`` and ends after ``duration`` seconds.
- ``lockstep`` (:mod:`av_plant_sim.lockstep`): the plant owns simulated time (``/clock``). t0 is
  ``start_time_ns`` (default: the wall clock at the plant's start, rounded to a whole second). It
  publishes /clock and the state for t_k = t0 + k ts, waits for the command stamped t_k,
  integrates one control period ``ts`` and publishes t_k+1. It starts sending once the controller
  is there (``min_subscribers`` vehicle/state subscribers and a control/command publisher),
  re-sends the current state if no command came within ``resend_period`` wall seconds, and ends
  after ``duration`` (default: the scenario's). The trajectory relative to t0 equals
  :func:`lpv_mpc_av.sim.simulate` of the same scenario and controller.

Faults of the stack (realtime only, :mod:`av_plant_sim.faults`): the command watchdog stops the
vehicle under control when no command came for ``command_timeout`` s, and a gap longer than
``max_gap`` (the plant got no CPU) pauses the run's clock instead of being integrated; both are
reported on /diagnostics (``<node>: plant``) and in the trajectory CSV.

Exit status: 0 when the scenario ran its duration; 3 (``EXIT_RUN_FAILED``) when the run failed:
the vehicle went more than ``abort_error_m`` from the reference or left the model's domain (the
log line says which and when); 2 for a bad configuration.

``trajectory_csv`` (optional) receives t_ns, the six states and the applied input, as exact
decimal floats, ``# key: value`` lines (origin_ns, loop_wall_s, hold_wall_s, ...) and an
``# aborted: ...`` line when the run stopped early (:mod:`av_plant_sim.trajectory`).
"""
from __future__ import annotations

import math
import sys
import time

from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import qos_policy_name_from_kind
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header

from av_foundation import params as P
from av_foundation.msg_math import NS_PER_S
from av_foundation.references import ReferenceError, make_reference
from av_foundation.ros import conv as C
from av_foundation.ros import qos as Q
from av_foundation.ros import topics as T
from av_foundation.ros.commands import command_reader, command_type_spec
from av_foundation.ros.params import (EXIT_OK, EXIT_RUN_FAILED, FRAME_ID, LOCKSTEP, MODE, REALTIME, ConfigError,
                                      Spec, declare, node_main, vehicle_specs)
from av_foundation.ros.topics import START
from av_plant_sim.lockstep import Lockstep
from av_plant_sim.plants import make_plant
from av_plant_sim.realtime import Realtime
from av_plant_sim.trajectory import read_trajectory, trajectory_info, write_trajectory  # noqa: F401  (the API)
from av_plant_sim.vehicle import DEFAULT_SUBSTEPS, PlantDomainError

NODE_NAME = "plant"
DEFAULT_SCENARIO = "u_shape"
WAIT_LOG_PERIOD_S = 5.0       # while holding for the first command: one log line this often
POLICIES = {REALTIME: Realtime, LOCKSTEP: Lockstep}


def specs() -> list[Spec]:
    s = vehicle_specs(read_only=True)
    s += [
        Spec("substeps", DEFAULT_SUBSTEPS, "RK4 substeps per integration step", 1, 1000, True),
        Spec("plant_model", "linear", "the simulated vehicle: " + " | ".join(P.PLANT_MODELS) + " (docs/plants.md)",
             read_only=True, choices=P.PLANT_MODELS),
        Spec("plant_params", "", "plant options: a YAML file, a CommonRoad set 1|2|3 or a Pacejka surface "
             "dry|wet|snow|ice ('' = config/plants/<plant_model>.yaml)", read_only=True),
        MODE,
        Spec("scenario", DEFAULT_SCENARIO, "scenario (ramp, parabola, u_shape, lane_change) or a path CSV: "
             "gives the initial state and the default duration", read_only=True),
        Spec("speed", 0.0, "path speed [m/s] for an untimed CSV path (0 = none)", 0.0, 200.0, True),
        Spec("initial_state", [0.0], "initial [Vx, Vy, psi, psidot, X, Y]; [0.0] = the scenario start",
             read_only=True),
        Spec("duration", 0.0, "run length [s] from the time origin t0 (simulated in lockstep, node clock in "
             "realtime); 0 = the scenario's", 0.0, 1e6, True),
        Spec("ts", 0.05, "lockstep control period [s] (must equal the controller's ts)", *P.MPC_RANGES["ts"][:2],
             True),
        Spec("integration_rate", 200.0, "realtime integration rate [Hz]", 1.0, 10000.0, True),
        Spec("publish_rate", 100.0, "realtime state publishing rate [Hz] (also while holding for the first "
             "command)", 1.0, 10000.0, True),
        Spec("start_time_ns", 0, "lockstep: the time origin t0 [ns] on the node clock; 0 = the wall clock at "
             "the plant's start rounded to a whole second. realtime: must be 0 (t0 = the first command's "
             "arrival)", read_only=True),
        Spec("trajectory_csv", "", "write the trajectory (t_ns, states, inputs) here at the end ('' = no)",
             read_only=True),
        Spec("abort_error_m", 100.0, "end the run as failed (exit 3) when more than this from the reference "
             "(0 = never), as lpv_mpc_av.sim.simulate does", 0.0, 1e9, True),
        Spec("command_timeout", 0.25, "realtime: no command for this many seconds starts the command watchdog: "
             "a controlled stop at watchdog_deceleration, steering held, until commands return (0 = off)",
             0.0, 60.0, True),
        Spec("watchdog_deceleration", 3.0, "realtime: the command watchdog's deceleration [m/s^2] (Vx is "
             "clamped just above the model's domain limit, never negative)", 0.1, 20.0, True),
        Spec("max_gap", 1.0, "realtime: a wall gap between two integrations longer than this [s] is a "
             "starvation (machine overloaded): not integrated, the run's clock paused, reported (0 = integrate "
             "any gap, in substeps)", 0.0, 3600.0, True),
        Spec("resend_period", 0.5, "lockstep: re-send the state after this many wall seconds without a "
             "command", 0.01, 60.0),
        Spec("start_subscribers", 1, "realtime: vehicle/start subscribers (the reference node) to wait for "
             "before publishing the held state (so before the first command), so the reference follows t0 at "
             "once; 0 = do not wait (a reference source of your own that does not use vehicle/start)", 0, 100,
             True),
        Spec("start_settle", 1.0, "realtime: wall seconds the vehicle/start subscribers must have been matched "
             "before the plant publishes the held state (and so gets its first command): DDS discovery is not "
             "symmetric, the reference may learn of the plant later than the plant of it", 0.0, 60.0, True),
        Spec("min_subscribers", 1, "vehicle/state subscribers to wait for before sending the first state "
             "(lockstep) or publishing the held state (realtime): the controller, and a recorder that must hold "
             "every state of the run", 0, 100, True),
        Spec("start_delay", 0.0, "lockstep: wall seconds to wait once the subscribers are there", 0.0, 600.0,
             True),
        FRAME_ID,
        Spec("child_frame_id", "base_link", "frame of the twist", read_only=True),
        command_type_spec(),
    ]
    return s


class PlantNode(Node):
    """The simulated vehicle; see the module docstring. It holds the parameters, the publishers and
    the run's record and converts messages; ``policy`` (:class:`av_plant_sim.policy.TimingPolicy`
    of ``mode``) decides when it integrates and publishes. ``exit_code`` is set when the run ends."""

    def __init__(self, *, context=None, **kwargs):
        super().__init__(NODE_NAME, context=context, **kwargs)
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
        self.plant = self.make_plant(x0, v)
        self.mode = v["mode"]
        self.duration = float(v["duration"] or self.reference.sim_time)
        try:
            self.ts_ns = P.MPCSettings(ts=v["ts"]).ts_ns
        except P.ParameterError as exc:
            raise ConfigError(str(exc)) from None
        self.ts = self.ts_ns / NS_PER_S
        self.csv = v["trajectory_csv"]
        self.abort_error_m = v["abort_error_m"]
        self.frame_id, self.child_frame_id = v["frame_id"] or C.MAP_FRAME, v["child_frame_id"]
        self.rows = []
        self.aborted = ""
        self.state_buf = Odometry()
        self.bad_commands = 0
        self.origin_ns = None         # t0: fixed at the shared start (lockstep: known, sent at the first command)
        self.started = False          # vehicle/start published, integrating
        self.t_up = time.monotonic()  # node built
        self.t_wall0 = None           # wall (monotonic) time of the start
        self.last_wait_log = self.t_up
        qos_errors = dict(incompatible_qos=self._incompatible_qos)
        self.state_pub = self.create_publisher(Odometry, C.STATE, Q.offered(T.STATE),
                                               event_callbacks=PublisherEventCallbacks(**qos_errors))
        self.start_pub = self.create_publisher(Header, START, Q.offered(T.START),
                                               event_callbacks=PublisherEventCallbacks(**qos_errors))
        cmd_type, self.read_command = command_reader(v["command_type"], self.vehicle)
        self.create_subscription(cmd_type, C.COMMAND, self.on_command, Q.requested(T.COMMAND),
                                 event_callbacks=SubscriptionEventCallbacks(**qos_errors))
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        start_ns = int(v["start_time_ns"])
        if start_ns < 0:
            raise ConfigError(f"start_time_ns must not be negative, got {start_ns}")
        self.clock_pub = self.create_publisher(ClockMsg, C.CLOCK, Q.offered(T.CLOCK)) if self.mode == LOCKSTEP \
            else None
        self.policy = POLICIES[self.mode](self, v, start_ns)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def make_plant(self, x0, v):
        """The simulated vehicle (one place builds it): av_plant_sim.plants.make_plant."""
        try:
            self.plant_cfg = P.plant_config(v["plant_model"], v["plant_params"] or None)
        except P.ParameterError as exc:
            raise ConfigError(str(exc)) from None
        try:
            plant = make_plant(self.plant_cfg, self.vehicle, x0, substeps=v["substeps"])
            plant.step((0.0, self.vehicle.mu * self.vehicle.g), 1e-3)  # the compiled kernel loaded now, not
            plant.reset(x0)                                           # in the run's first step (a gap)
            return plant
        except (PlantDomainError, ValueError) as exc:
            raise ConfigError(f"initial_state: {exc}") from None

    # -------------------------------------------------------------- parameters, QoS events
    def _on_set_parameters(self, parameters):
        for p in parameters:
            if p.name == "use_sim_time":
                return SetParametersResult(
                    successful=False, reason=f"use_sim_time cannot change while the plant runs (mode {self.mode}: "
                    f"{self.policy.SIM_TIME_REASON}); restart the node to change it")
        return SetParametersResult(successful=True)

    def _incompatible_qos(self, event):
        self.get_logger().error(
            f"incompatible QoS with a peer ({qos_policy_name_from_kind(event.last_policy_kind)}, "
            f"{event.total_count} so far): see docs/running_nodes.md for each topic's QoS")

    # -------------------------------------------------------------- messages
    def publish_state(self, t_ns: int) -> None:
        self.state_pub.publish(C.state_msg(t_ns, self.plant.x, self.frame_id, self.child_frame_id, self.state_buf))

    def publish_clock(self, t_ns: int) -> None:
        self.clock_pub.publish(C.clock_msg(t_ns))

    def on_command(self, msg):
        try:
            t_ns, u = self.read_command(msg, self.plant.x)
        except C.ConversionError as exc:
            self.bad_commands += 1
            self.get_logger().warning(f"ignored command: {exc}", throttle_duration_sec=1.0)
            return
        if self.exit_code is not None:
            return
        self.policy.on_command(t_ns, u)

    # -------------------------------------------------------------- the shared start
    def start(self, origin_ns: int) -> None:
        """Fix t0, publish vehicle/start, begin the run."""
        self.origin_ns = int(origin_ns)
        self.started = True
        self.t_wall0 = time.monotonic()
        msg = Header(frame_id=self.frame_id)
        C.set_stamp(msg.stamp, self.origin_ns)
        self.start_pub.publish(msg)
        self.get_logger().info(
            f"started: t0 = {self.origin_ns // NS_PER_S}.{self.origin_ns % NS_PER_S:09d} s (published on "
            f"{self.resolve_topic_name(START)}) after holding {self.t_wall0 - self.t_up:.2f} s for the first command")

    def log_waiting(self, what: str) -> None:
        now = time.monotonic()
        if now - self.last_wait_log >= WAIT_LOG_PERIOD_S:
            self.last_wait_log = now
            self.get_logger().info(f"holding at the initial state for {now - self.t_up:.0f} s: {what}")

    # -------------------------------------------------------------- the end of the run
    def check_divergence(self, t_rel: float) -> None:
        """Set ``aborted`` when the vehicle is more than abort_error_m from the reference at t_rel."""
        ref = self.reference.sample([t_rel])
        x = self.plant.x
        if math.hypot(x[4] - ref.x[0], x[5] - ref.y[0]) > self.abort_error_m:
            self.aborted = f"diverged: more than {self.abort_error_m} m from the reference at t = {t_rel:.2f} s"

    def finish(self):
        """Publish the last state, write the trajectory, log the summary and set ``exit_code``."""
        t, row = self.policy.end()
        if row is not None:
            self.rows.append(row)
        self.publish_state(t)
        if self.clock_pub is not None:
            self.publish_clock(t)
        wall = time.monotonic() - (self.t_wall0 or time.monotonic())
        sim = (t - self.origin_ns) / NS_PER_S
        if self.csv:
            write_trajectory(self.csv, self.rows, self.aborted, info=self.info(wall))
        try:  # the last state is already delivered (shared memory); give acks a moment
            self.state_pub.wait_for_all_acked(Duration(seconds=0.3))
        except Exception:  # noqa: BLE001 - best effort before exiting
            pass
        summary = (f"t = {sim:.3f} s of {self.duration:g} s ({len(self.rows) - 1} steps, {wall:.2f} s wall"
                   f"{self.policy.summary(sim, wall)})" + (f"; trajectory in {self.csv}" if self.csv else ""))
        if self.aborted:
            self.get_logger().error(f"run FAILED at {summary}: {self.aborted} (exit {EXIT_RUN_FAILED})")
            self.exit_code = EXIT_RUN_FAILED
        else:
            self.get_logger().info(f"run over at {summary}")
            self.exit_code = EXIT_OK

    def info(self, wall: float) -> dict:
        return {**self.policy.info(), "mode": self.mode, "origin_ns": self.origin_ns, "duration_s": self.duration,
                "loop_wall_s": wall, "hold_wall_s": (self.t_wall0 or time.monotonic()) - self.t_up,
                "resends": self.policy.resends, "bad_commands": self.bad_commands}

    def close(self):
        """Stopped by a signal: the trajectory so far, marked as such."""
        if self.exit_code is None and self.csv:
            rows = list(self.rows)
            row = self.policy.interrupted_row()
            if row is not None:
                rows.append(row)
            wall = time.monotonic() - self.t_wall0 if self.t_wall0 else 0.0
            write_trajectory(self.csv, rows, self.aborted or ("stopped by a signal" if self.started else
                                                              "stopped by a signal before the start"),
                             info=self.info(wall))


def main(argv=None) -> int:
    return node_main(NODE_NAME, __doc__, specs(), lambda context, stop: PlantNode(context=context), argv)


if __name__ == "__main__":
    sys.exit(main())
