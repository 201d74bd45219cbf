"""The run's topic contract per mode, resolved against a namespace, and the run's time origin.

Which topics a complete run bag holds (``lpv-mpc bag validate --contract [MODE]``):

- both modes: vehicle/state, control/command, reference/path, reference/full_path,
  controller/predicted_path, vehicle/start (the plant's time origin, latched) and /diagnostics;
- lock-step additionally /clock (the plant owns simulated time); a real-time run has none.

Relative names are resolved against the run's namespace (``/car1`` -> ``/car1/vehicle/state``);
/diagnostics and /clock are absolute (ROS conventions). No ROS needed.
"""
from __future__ import annotations

from av_foundation.ros import topics as T

MODES = ("lockstep", "realtime")
START = "vehicle/start"
DEBUG = "controller/debug"
MODE_KEY = "lpv_mpc_av.mode"  # custom_data entry naming the run's mode, when known

# the run topics are relative (contract item 1), whatever spelling topics.py has at the moment
_BOTH = tuple(n.lstrip("/") for n in (T.STATE, T.COMMAND, T.REFERENCE, T.FULL_PATH, T.PREDICTED,
                                      START)) + ("/" + T.DIAGNOSTICS.lstrip("/"),)
_CLOCK = "/" + T.CLOCK.lstrip("/")


def resolve(name: str, namespace: str = "/") -> str:
    """ROS name resolution of a topic name against ``namespace`` (no remapping, no ~)."""
    if name.startswith("/"):
        return name
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{name}"


def contract_topics(mode: str, namespace: str = "/") -> list[str]:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, not {mode!r}")
    names = list(_BOTH) + ([_CLOCK] if mode == "lockstep" else [])
    return [resolve(n, namespace) for n in names]


def find_namespace(topics) -> str:
    """The namespace of a bag's run topics: the prefix of its ``.../vehicle/state`` (or "/")."""
    state = T.STATE.lstrip("/")
    hits = sorted(t for t in topics if t == "/" + state or t.endswith("/" + state))
    if not hits:
        return "/"
    prefix = hits[0][: -len(state) - 1]
    return prefix or "/"


def bag_topic(topics, name: str, namespace: str | None = None) -> str:
    """The bag's name of a contract topic: resolved against ``namespace`` (default: the bag's
    own, see :func:`find_namespace`)."""
    if name in (T.CLOCK, T.DIAGNOSTICS) or name.lstrip("/") in ("clock", "diagnostics"):
        return "/" + name.lstrip("/")
    name = name.lstrip("/")  # the run topics: relative, in the bag's namespace
    return resolve(name, find_namespace(topics) if namespace is None else namespace)


def detect_mode(topics, custom_data: dict | None = None) -> str:
    """The run's mode: custom_data's ``lpv_mpc_av.mode`` if recorded, else lock-step when the bag
    has /clock, else real time."""
    mode = (custom_data or {}).get(MODE_KEY)
    if mode in MODES:
        return mode
    return "lockstep" if _CLOCK in set(topics) else "realtime"
