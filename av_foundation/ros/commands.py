"""The command message types the controller publishes and the plant takes (``command_type``).

- ``joint_state`` (default): sensor_msgs/JointState, name = [steering_angle, acceleration],
  position = [delta rad, a m/s^2] (:func:`av_foundation.ros.conv.command_msg`).
- ``ackermann``: ackermann_msgs/AckermannDriveStamped.
- ``autoware``: autoware_control_msgs/Control.

What goes into each field is computed here without ROS, from the MPC's plan
(:func:`planned_command`, then :func:`ackermann_fields` / :func:`autoware_fields`, plain dicts);
the message objects are built by :class:`CommandPublisher` / :func:`command_reader` in the nodes.
A message package is imported only when its type is selected; when it is not installed the node
stops with a :class:`~av_foundation.ros.params.ConfigError` naming the package (exit code 2).
Field meanings, units and stamps: docs/commands.md.
"""
from __future__ import annotations

import importlib
import math
from dataclasses import dataclass

from av_foundation.msg_math import join_ns, split_ns

JOINT_STATE, ACKERMANN, AUTOWARE = "joint_state", "ackermann", "autoware"
COMMAND_TYPES = (JOINT_STATE, ACKERMANN, AUTOWARE)
# command_type -> (ROS package, module, message class, distribution package to install)
MESSAGE_TYPES = {
    JOINT_STATE: ("sensor_msgs", "sensor_msgs.msg", "JointState", "ros-$ROS_DISTRO-sensor-msgs"),
    ACKERMANN: ("ackermann_msgs", "ackermann_msgs.msg", "AckermannDriveStamped", "ros-$ROS_DISTRO-ackermann-msgs"),
    AUTOWARE: ("autoware_control_msgs", "autoware_control_msgs.msg", "Control",
               "ros-$ROS_DISTRO-autoware-control-msgs"),
}


class CommandError(ValueError):
    """A received command message is unusable (non-finite values)."""


def command_type_spec(read_only: bool = True):
    """The ``command_type`` parameter, as declared by the controller and the plant."""
    from av_foundation.ros.params import Spec
    return Spec("command_type", JOINT_STATE,
                "message type on control/command: joint_state (sensor_msgs/JointState) | ackermann "
                "(ackermann_msgs/AckermannDriveStamped) | autoware (autoware_control_msgs/Control)"
                + (" (read-only: restart the node to change it)" if read_only else ""),
                read_only=read_only, choices=COMMAND_TYPES)


# ------------------------------------------------------------------ planned values (no ROS)
@dataclass(frozen=True)
class PlannedCommand:
    """The values every command type is filled from, for the state stamped ``t_ns``.

    delta: steering angle applied from t_ns for one period Ts (zero-order hold) [rad];
    accel_input: the model's longitudinal input a over that period [m/s^2] (what JointState
      carries; the drive force per mass, which also overcomes rolling resistance and cornering
      drag: Vx' = a - mu g - Fyf sin(delta) / m + psidot Vy);
    accel: the net longitudinal acceleration dVx/dt that input gives at the answered state
      [m/s^2] (what a vehicle's acceleration controller tracks: ackermann / autoware);
    delta_rate: the planned steering rate over the period, (delta_{k+1} - delta_k) / Ts [rad/s];
    speed: the planned Vx at t_ns + Ts [m/s];
    jerk: 0 (the model has no jerk) [m/s^3];
    planned: False when the values are the safe command's, not the MPC's (no plan).
    """
    t_ns: int
    ts: float
    delta: float
    accel: float
    delta_rate: float
    speed: float
    jerk: float = 0.0
    planned: bool = True
    accel_input: float = math.nan


def _usable_state(x) -> bool:
    try:
        return len(x) >= 6 and all(math.isfinite(float(v)) for v in x[:6]) and float(x[0]) > 1e-3
    except TypeError:
        return False


def net_acceleration(x, delta: float, a: float, vehicle) -> float:
    """dVx/dt of the vehicle model at state x with input (delta, a). Without a usable state
    (non-finite, Vx <= 0: the model is singular there) the straight-line value a - mu g."""
    from av_foundation.model import dynamics
    if _usable_state(x):
        v = float(dynamics(x, (delta, a), vehicle)[0])
        if math.isfinite(v):
            return v
    return float(a) - vehicle.mu * vehicle.g


def input_acceleration(x, delta: float, accel: float, vehicle) -> float:
    """The model input a that gives the net acceleration ``accel`` at state x with steering
    ``delta`` (the inverse of :func:`net_acceleration`; Vx' is affine in a)."""
    return float(accel) - net_acceleration(x, delta, 0.0, vehicle)


def planned_command(t_ns: int, u, result, x_meas, ts: float, vehicle,
                    prev: PlannedCommand | None = None) -> PlannedCommand:
    """PlannedCommand of the command ``u`` = (delta, a) answering the state ``x_meas`` at ``t_ns``.

    With an MPC result: delta_rate from its input plan (u_plan[1] - u_plan[0]) / Ts, speed =
    its predicted Vx at the next step (x_pred[1, 0]). Without one (the safe command): delta_rate 0
    (hold the angle), speed = measured Vx + accel Ts, or, when the state is not finite, the
    previous planned speed + accel Ts; never below 0 and never NaN. ``vehicle``: the controller's
    VehicleParams (for the net acceleration)."""
    delta, a = float(u[0]), float(u[1])
    accel = net_acceleration(x_meas, delta, a, vehicle)
    if result is not None and getattr(result, "u_plan", None) is not None and len(result.u_plan) >= 2 \
            and getattr(result, "x_pred", None) is not None and len(result.x_pred) >= 2:
        rate = (float(result.u_plan[1][0]) - float(result.u_plan[0][0])) / ts
        speed = float(result.x_pred[1][0])
        if math.isfinite(rate) and math.isfinite(speed):
            return PlannedCommand(int(t_ns), ts, delta, accel, rate, speed, accel_input=a)
    vx = float(x_meas[0]) if x_meas is not None and len(x_meas) > 0 else math.nan
    if not math.isfinite(vx):
        vx = prev.speed if prev is not None else 0.0
    return PlannedCommand(int(t_ns), ts, delta, accel, 0.0, max(0.0, vx + accel * ts), planned=False,
                          accel_input=a)


def ackermann_fields(pc: PlannedCommand, frame_id: str = "base_link") -> dict:
    """ackermann_msgs/AckermannDriveStamped field values: header stamped with the answered state's
    stamp (as the JointState command), steering_angle = delta, steering_angle_velocity = the planned
    rate (signed), speed = planned Vx at the next step, acceleration = the net dVx/dt (signed),
    jerk = 0."""
    return {"stamp_ns": pc.t_ns, "frame_id": frame_id,
            "steering_angle": pc.delta, "steering_angle_velocity": pc.delta_rate,
            "speed": pc.speed, "acceleration": pc.accel, "jerk": pc.jerk}


def autoware_fields(pc: PlannedCommand, stamp_ns: int) -> dict:
    """autoware_control_msgs/Control field values. ``stamp_ns``: when the command was made (the
    node clock at publishing; in lock-step the answered state's stamp, see docs/commands.md), used
    for Control.stamp and both parts' stamps as Autoware's trajectory follower fills them;
    control_time left 0 (not set) as Autoware's follower does."""
    return {"stamp_ns": int(stamp_ns), "control_time_ns": 0,
            "steering_tire_angle": pc.delta, "steering_tire_rotation_rate": pc.delta_rate,
            "is_defined_steering_tire_rotation_rate": True,
            "velocity": pc.speed, "acceleration": pc.accel, "jerk": pc.jerk,
            "is_defined_acceleration": True, "is_defined_jerk": False}


def input_of(values: dict, command_type: str) -> tuple[int, tuple[float, float]]:
    """(stamp ns, (delta, a)) of a command's field dict (the inverse the plant applies).
    CommandError when delta or a is not finite."""
    if command_type == ACKERMANN:
        u = (values["steering_angle"], values["acceleration"])
    elif command_type == AUTOWARE:
        u = (values["steering_tire_angle"], values["acceleration"])
    else:
        raise ValueError(f"command_type {command_type!r} has no field dict")
    u = (float(u[0]), float(u[1]))
    if not all(math.isfinite(v) for v in u):
        raise CommandError(f"{command_type} command is not finite: delta = {u[0]}, a = {u[1]}")
    return int(values["stamp_ns"]), u


# ------------------------------------------------------------------ message objects (ROS)
def message_class(command_type: str):
    """The message class of ``command_type``, imported now. ConfigError naming the missing
    package (and how to get it) when it is not installed."""
    from av_foundation.ros.params import ConfigError
    if command_type not in MESSAGE_TYPES:
        raise ConfigError(f"command_type {command_type!r} is not one of {', '.join(COMMAND_TYPES)}")
    pkg, module, cls, apt = MESSAGE_TYPES[command_type]
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as exc:
        raise ConfigError(
            f"command_type {command_type} needs the ROS interface package {pkg} ({pkg}/msg/{cls}), "
            f"which is not installed ({exc}): on a ROS install `apt install {apt}` or source a "
            f"workspace that has it; in a pip venv `python -m lpv_mpc_av.tools.build_interfaces "
            f"<venv>` builds it") from None


def _set_time(stamp, t_ns: int) -> None:
    stamp.sec, stamp.nanosec = split_ns(max(0, int(t_ns)))


def _time_ns(stamp) -> int:
    return join_ns(stamp.sec, stamp.nanosec)


def build_message(cls, command_type: str, values: dict):
    """A message of ``cls`` filled from the field dict of :func:`ackermann_fields` /
    :func:`autoware_fields`."""
    m = cls()
    if command_type == ACKERMANN:
        _set_time(m.header.stamp, values["stamp_ns"])
        m.header.frame_id = values["frame_id"]
        d = m.drive
        for k in ("steering_angle", "steering_angle_velocity", "speed", "acceleration", "jerk"):
            setattr(d, k, float(values[k]))
    elif command_type == AUTOWARE:
        for part in (m, m.lateral, m.longitudinal):
            _set_time(part.stamp, values["stamp_ns"])
            _set_time(part.control_time, values["control_time_ns"])
        lat, lon = m.lateral, m.longitudinal
        lat.steering_tire_angle = float(values["steering_tire_angle"])
        lat.steering_tire_rotation_rate = float(values["steering_tire_rotation_rate"])
        lat.is_defined_steering_tire_rotation_rate = bool(values["is_defined_steering_tire_rotation_rate"])
        lon.velocity = float(values["velocity"])
        lon.acceleration = float(values["acceleration"])
        lon.jerk = float(values["jerk"])
        lon.is_defined_acceleration = bool(values["is_defined_acceleration"])
        lon.is_defined_jerk = bool(values["is_defined_jerk"])
    else:
        raise ValueError(f"command_type {command_type!r} is not built from fields")
    return m


def message_fields(msg, command_type: str) -> dict:
    """The field dict of a received ackermann / autoware command message."""
    if command_type == ACKERMANN:
        d = msg.drive
        return {"stamp_ns": _time_ns(msg.header.stamp), "frame_id": msg.header.frame_id,
                "steering_angle": d.steering_angle, "steering_angle_velocity": d.steering_angle_velocity,
                "speed": d.speed, "acceleration": d.acceleration, "jerk": d.jerk}
    if command_type == AUTOWARE:
        lat, lon = msg.lateral, msg.longitudinal
        return {"stamp_ns": _time_ns(msg.stamp), "control_time_ns": _time_ns(msg.control_time),
                "steering_tire_angle": lat.steering_tire_angle,
                "steering_tire_rotation_rate": lat.steering_tire_rotation_rate,
                "is_defined_steering_tire_rotation_rate": lat.is_defined_steering_tire_rotation_rate,
                "velocity": lon.velocity, "acceleration": lon.acceleration, "jerk": lon.jerk,
                "is_defined_acceleration": lon.is_defined_acceleration, "is_defined_jerk": lon.is_defined_jerk}
    raise ValueError(f"command_type {command_type!r} has no field dict")


class CommandPublisher:
    """The controller's ``control/command`` publisher for ``command_type``.

    ``make(t_ns, u, result, x, now_ns)`` builds the message answering the state at ``t_ns``;
    ``publish(msg)`` sends it (also used to re-send the previous answer)."""

    def __init__(self, node, command_type: str, topic: str, qos, frame_id: str = "base_link", vehicle=None,
                 create=None):
        from av_foundation.params import VehicleParams
        self.command_type = command_type
        self.vehicle = vehicle if vehicle is not None else VehicleParams()
        self.cls = message_class(command_type)   # ConfigError when the package is missing
        self.frame_id = frame_id
        # ``create(cls, topic)``: the node's own publisher factory (QoS and event callbacks)
        self.pub = create(self.cls, topic) if create is not None else node.create_publisher(self.cls, topic, qos)
        self.last: PlannedCommand | None = None

    def make(self, t_ns: int, u, result, x, now_ns: int, ts: float):
        if self.command_type == JOINT_STATE:
            from av_foundation.ros.conv import command_msg
            return command_msg(t_ns, u)
        pc = planned_command(t_ns, u, result, x, ts, self.vehicle, self.last)
        self.last = pc
        if self.command_type == ACKERMANN:
            return build_message(self.cls, ACKERMANN, ackermann_fields(pc, self.frame_id))
        return build_message(self.cls, AUTOWARE, autoware_fields(pc, now_ns))

    def publish(self, msg) -> None:
        self.pub.publish(msg)

    def get_subscription_count(self) -> int:
        return self.pub.get_subscription_count()


def command_reader(command_type: str, vehicle=None):
    """(message class, read) for the plant: ``read(msg, x) -> (stamp ns, np.ndarray (delta, a))``
    with a the model input that gives the message's net acceleration at the plant's state x
    (``vehicle``: the plant's VehicleParams); raises ros_conv.ConversionError for an unusable
    message (malformed, non-finite)."""
    import numpy as np

    from av_foundation.ros import conv as C
    from av_foundation.params import VehicleParams
    cls = message_class(command_type)
    if command_type == JOINT_STATE:
        return cls, lambda msg, x=None: C.command_from_msg(msg)
    p = vehicle if vehicle is not None else VehicleParams()

    def read(msg, x):
        try:
            t_ns, (delta, accel) = input_of(message_fields(msg, command_type), command_type)
        except CommandError as exc:
            raise C.ConversionError(str(exc)) from None
        return t_ns, np.array([delta, input_acceleration(x, delta, accel, p)], dtype=float)

    return cls, read


__all__ = ["JOINT_STATE", "ACKERMANN", "AUTOWARE", "COMMAND_TYPES", "MESSAGE_TYPES", "CommandError",
           "PlannedCommand", "planned_command", "net_acceleration", "input_acceleration", "ackermann_fields",
           "autoware_fields", "input_of",
           "message_class", "build_message", "message_fields", "CommandPublisher", "command_reader",
           "command_type_spec"]
