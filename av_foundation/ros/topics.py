"""The run's topic contract: which topics a run publishes, their types and durability.

Node topics are **relative** names, so a node started with ``--ros-args -r __ns:=/car1`` uses
``/car1/vehicle/state`` and so on; without a namespace they resolve to ``/vehicle/state``, ...
as before. ``/diagnostics`` and ``/clock`` stay absolute (ROS conventions: the diagnostic
aggregator and the time source listen there; remap ``/clock`` per vehicle for lock-step runs
of several vehicles on one domain). :func:`resolve` gives the name a topic has in a namespace.
"""
from __future__ import annotations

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

# Published transient local (latched): a late subscriber still gets the last message.
LATCHED: frozenset[str] = frozenset({FULL_PATH, START})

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
