"""The run's topic contract: which topics a run publishes, their types, and the QoS each side uses.

:data:`OFFERED` is what the package's publishers offer and :data:`REQUESTED` what its subscribers
ask for, in the ROS-free :class:`Qos`; :func:`av_foundation.ros.qos.profile` makes the rclpy
profile. :data:`LATCHED` (transient local) follows from :data:`OFFERED`.

Node topics are **relative** names, so a node started with ``--ros-args -r __ns:=/car1`` uses
``/car1/vehicle/state`` and so on; without a namespace they resolve to ``/vehicle/state``, ...
as before. ``/diagnostics`` and ``/clock`` stay absolute (ROS conventions: the diagnostic
aggregator and the time source listen there; remap ``/clock`` per vehicle for lock-step runs
of several vehicles on one domain). :func:`resolve` gives the name a topic has in a namespace.
"""
from __future__ import annotations

from dataclasses import dataclass

STATE = "vehicle/state"
START = "vehicle/start"        # std_msgs/Header, latched: the run's time origin (plant)
COMMAND = "control/command"
REFERENCE = "reference/path"
FULL_PATH = "reference/full_path"
PREDICTED = "controller/predicted_path"
DEBUG = "controller/debug"     # the controller's per-step figures
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"

TOPIC_TYPES: dict[str, str] = {
    STATE: "nav_msgs/msg/Odometry",
    COMMAND: "sensor_msgs/msg/JointState",
    REFERENCE: "nav_msgs/msg/Path",
    FULL_PATH: "nav_msgs/msg/Path",
    PREDICTED: "nav_msgs/msg/Path",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    CLOCK: "rosgraph_msgs/msg/Clock",
    START: "std_msgs/msg/Header",
    DEBUG: "diagnostic_msgs/msg/DiagnosticArray",
}



@dataclass(frozen=True)
class Qos:
    """A topic's QoS: reliable or best effort, KEEP_LAST ``depth``, transient local (latched) or volatile."""
    reliable: bool = True
    depth: int = 10
    latched: bool = False


RELIABLE = Qos()
LATCHED_QOS = Qos(depth=1, latched=True)
STATE_HISTORY = 100  # the plant's state writer keeps 1 s at 100 Hz for a stalled reliable reader (a recorder)

# What the package's own publishers offer.
OFFERED: dict[str, Qos] = {
    STATE: Qos(depth=STATE_HISTORY),
    START: LATCHED_QOS,            # the run's time origin: a late subscriber still gets it
    COMMAND: RELIABLE,
    REFERENCE: LATCHED_QOS,        # the current window: a controller that starts late gets it at once
    FULL_PATH: LATCHED_QOS,
    PREDICTED: RELIABLE,
    DEBUG: RELIABLE,
    DIAGNOSTICS: RELIABLE,
    CLOCK: Qos(depth=1),           # the lock-step plant's /clock
}

# What the package's own subscribers request (the controller's state and path QoS can be
# overridden with ROS QoS overrides, docs/controller_node.md).
REQUESTED: dict[str, Qos] = {
    STATE: Qos(reliable=False),    # best effort: matches every odometry publisher
    REFERENCE: Qos(depth=1),       # reliable + volatile: matches default-QoS and latched planners
    COMMAND: RELIABLE,
    START: LATCHED_QOS,
    CLOCK: Qos(reliable=False, depth=1),
}

# Published transient local (latched): a late subscriber still gets the last message.
LATCHED: frozenset[str] = frozenset(t for t, q in OFFERED.items() if q.latched)

DEFAULT_TOPICS: list[str] = list(TOPIC_TYPES)   # what a run records

# What every run bag must hold (``lpv-mpc bag validate --contract``): vehicle/start and
# controller/debug are recorded when published, but bags of older runs have neither.
REQUIRED_TOPICS: list[str] = [t for t in DEFAULT_TOPICS if t not in (START, DEBUG)]

# Never recorded by ``--all`` (ROS infrastructure, not run data).
ALL_EXCLUDED: frozenset[str] = frozenset({"/rosout", "/parameter_events"})

# JointState names on /control/command
STEERING_NAME = "steering_angle"
ACCEL_NAME = "acceleration"


def resolve(name: str, namespace: str = "/") -> str:
    """The fully qualified name of topic ``name`` for a node in ``namespace`` (no remapping):
    ``resolve(STATE) == "/vehicle/state"``, ``resolve(STATE, "/car1") == "/car1/vehicle/state"``;
    absolute names stay as they are."""
    if name.startswith("/"):
        return name
    ns = "/" + (namespace or "").strip("/")
    return (ns.rstrip("/") + "/" + name) if ns != "/" else "/" + name
