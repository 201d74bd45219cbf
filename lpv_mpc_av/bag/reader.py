"""Read recorded bags without ROS (rosbags' AnyReader), with errors that name the problem.

- :func:`read_bag` -> ``{topic: [(log_time_ns, decoded_msg), ...]}``
- :func:`load_run` -> :class:`Run` with numpy arrays for the run contract's topics (state,
  command, diagnostics, the last full reference path), the input of the offline report.

Decoded messages are rosbags dataclasses with the ROS field names (``msg.pose.pose.position.x``).
"""
from __future__ import annotations

import math
import pathlib
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from . import metadata as md_mod
from av_foundation.ros import topics as T
from av_foundation.ros.commands import ACKERMANN, AUTOWARE, JOINT_STATE, message_fields
from .errors import (BagCorruptError, BagError, BagNotFoundError, BagTruncatedError,
                     MissingTopicsError, UnknownMessageTypeError)

NS = 1_000_000_000


def _diagnose(bag_dir: pathlib.Path, err: Exception) -> BagError:
    """Turn a rosbags failure into the precise problem, found by scanning the MCAP."""
    from .mcapscan import scan_mcap
    from .tools import find_mcap
    try:
        mcap = find_mcap(bag_dir)
        scan = scan_mcap(mcap, validate_crcs=True, strict=False)
    except BagError as exc:
        return exc
    if scan.problem or scan.bad_chunks:
        if scan.bad_chunks:
            where = f"damaged chunk at byte {scan.bad_chunks[0][0]}: {scan.bad_chunks[0][1]}"
        else:
            where = scan.problem
        cls = BagTruncatedError if not scan.bad_chunks and "ends" in scan.problem else BagCorruptError
        return cls(f"bag {bag_dir}: {mcap.name}: {where} (try `lpv-mpc bag repair {bag_dir}`)",
                   path=mcap, offset=scan.problem_offset)
    text = " ".join(str(a) for a in getattr(err, "args", ())) or type(err).__name__
    return BagCorruptError(f"bag {bag_dir}: cannot be read: {text}", path=bag_dir)


@contextmanager
def open_bag(bag_dir):
    """An open rosbags AnyReader on a bag directory; every failure becomes a BagError."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import get_types_from_msg

    bag_dir = pathlib.Path(bag_dir)
    if not bag_dir.exists():
        raise BagNotFoundError(f"no bag at {bag_dir}")
    if not bag_dir.is_dir():
        raise BagNotFoundError(f"{bag_dir} is not a bag directory (expected a folder with "
                               "metadata.yaml and an .mcap file)")
    md = md_mod.read(bag_dir)  # MetadataError with a repair hint when missing or broken
    for p in md.relative_file_paths:
        if not (bag_dir / p).is_file():
            raise BagNotFoundError(f"bag {bag_dir}: file {p} listed in metadata.yaml is missing")
    reader = AnyReader([bag_dir])
    try:
        reader.open()
    except (AnyReaderError, Exception) as exc:  # noqa: BLE001 - rosbags raises several kinds
        raise _diagnose(bag_dir, exc) from None
    try:
        # Types without a definition in the bag: try the installed ones, else say so.
        for conn in reader.connections:
            empty = not (getattr(conn.msgdef, "data", "") or "").strip()
            if empty or conn.msgtype not in reader.typestore.fielddefs:
                from .msgdefs import message_definition
                try:
                    text, _ = message_definition(conn.msgtype)
                except UnknownMessageTypeError:
                    raise UnknownMessageTypeError(
                        f"bag {bag_dir}: topic {conn.topic} has unknown message type "
                        f"{conn.msgtype} (no definition in the bag, none installed)",
                        conn.msgtype) from None
                reader.typestore.register(get_types_from_msg(text, conn.msgtype))
        yield reader
    finally:
        reader.close()


def read_bag(bag_dir, topics=None, *, require=()) -> dict[str, list[tuple[int, object]]]:
    """Every message of the bag (or of ``topics``) decoded, in log-time order per topic.

    ``require``: topics that must be in the bag (MissingTopicsError otherwise); topics named in
    ``topics`` but absent are returned as empty lists. A name that is not in the bag as given
    is looked up as a run-contract topic in the bag's namespace (``vehicle/state`` or
    ``/vehicle/state`` -> ``/car1/vehicle/state``); the result is keyed by the names asked for.
    """
    from rosbags.highlevel import AnyReaderError

    from .contract import bag_topic
    bag_dir = pathlib.Path(bag_dir)
    with open_bag(bag_dir) as reader:
        present = {c.topic for c in reader.connections}

        def name_in_bag(t):
            return t if t in present else bag_topic(present, t)
        missing = [t for t in require if name_in_bag(t) not in present]
        if missing:
            raise MissingTopicsError(f"bag {bag_dir} lacks expected topics: {', '.join(missing)}"
                                     f" (has: {', '.join(sorted(present)) or 'none'})", missing)
        asked = sorted(present) if topics is None else list(topics)
        key = {name_in_bag(t): t for t in asked}
        out: dict[str, list] = {t: [] for t in asked}
        conns = [c for c in reader.connections if c.topic in key]
        try:
            for conn, t, raw in reader.messages(connections=conns):
                out[key[conn.topic]].append((t, reader.deserialize(raw, conn.msgtype)))
        except (AnyReaderError, Exception) as exc:  # noqa: BLE001
            if isinstance(exc, BagError):
                raise
            raise _diagnose(bag_dir, exc) from None
    return out


# --- the run contract as arrays ------------------------------------------------------------
def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * NS + int(header.stamp.nanosec)


def _yaw(q) -> float:
    from av_foundation.msg_math import quat_to_yaw
    return quat_to_yaw(q.x, q.y, q.z, q.w)


@dataclass
class StateSeries:
    """``vehicle/state``: t (log time, s since the run's origin), stamp (header, s since the
    origin), stamp_ns (header, absolute ns), log_ns and the state [Vx, Vy, yaw, yaw_rate, X, Y]
    as separate arrays."""
    t: np.ndarray
    stamp: np.ndarray
    log_ns: np.ndarray
    stamp_ns: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    x: np.ndarray
    y: np.ndarray

    def __len__(self):
        return len(self.t)

    def as_matrix(self) -> np.ndarray:
        """(N, 6) rows [Vx, Vy, yaw, yaw_rate, X, Y] (the controller's state order)."""
        return np.column_stack([self.vx, self.vy, self.yaw, self.yaw_rate, self.x, self.y])


@dataclass
class CommandSeries:
    """``control/command``: steering angle delta (rad) and acceleration a (m/s^2); times as in
    :class:`StateSeries`. ``command_type`` (av_foundation.ros.commands) says what a is:
    joint_state (sensor_msgs/JointState), the model's longitudinal input; ackermann
    (AckermannDriveStamped, header stamp) and autoware (autoware_control_msgs/Control, its
    ``stamp``), the net dVx/dt the message carries (docs/commands.md)."""
    t: np.ndarray
    stamp: np.ndarray
    log_ns: np.ndarray
    stamp_ns: np.ndarray
    delta: np.ndarray
    a: np.ndarray
    command_type: str = "joint_state"

    def __len__(self):
        return len(self.t)


@dataclass
class DiagnosticSample:
    t: float
    name: str
    level: int
    message: str
    values: dict


@dataclass
class PathData:
    """A nav_msgs/Path as arrays (X, Y, yaw per pose)."""
    t: float
    frame_id: str
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray

    def __len__(self):
        return len(self.x)


def _path(msg, t: float) -> PathData:
    poses = msg.poses
    return PathData(t=t, frame_id=msg.header.frame_id,
                    x=np.array([p.pose.position.x for p in poses], dtype=float),
                    y=np.array([p.pose.position.y for p in poses], dtype=float),
                    yaw=np.array([_yaw(p.pose.orientation) for p in poses], dtype=float))


@dataclass
class Run:
    """A recorded run. Times are relative to the run's origin ``t0_ns`` (contract item 7): the
    ``vehicle/start`` stamp when the bag has it, else the first ``vehicle/state`` stamp."""
    path: pathlib.Path
    t0_ns: int
    counts: dict
    state: StateSeries
    command: CommandSeries
    diagnostics: list = field(default_factory=list)   # DiagnosticSample, in time order
    full_path: PathData | None = None                 # last /reference/full_path
    messages: dict = field(default_factory=dict, repr=False)  # read_bag() result

    def diagnostic_keys(self) -> list[tuple[str, str]]:
        return sorted({(d.name, k) for d in self.diagnostics for k in d.values})

    def diagnostic(self, key: str, name: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(t, value) of one diagnostics key (values parsed as float, NaN when not numeric),
        optionally only from the DiagnosticStatus called ``name``."""
        ts, vs = [], []
        for d in self.diagnostics:
            if key in d.values and (name is None or d.name == name):
                ts.append(d.t)
                try:
                    vs.append(float(d.values[key]))
                except ValueError:
                    vs.append(math.nan)
        return np.array(ts, dtype=float), np.array(vs, dtype=float)

    def path_at(self, topic: str, index: int = -1) -> PathData | None:
        """A nav_msgs/Path message of ``topic`` (default: the last) as arrays."""
        items = self.messages.get(topic) or []
        if not items:
            return None
        t, msg = items[index]
        return _path(msg, (t - self.t0_ns) / NS)


START = "vehicle/start"


def _command_type(m) -> str:
    """The command type of a decoded control/command message (by its fields)."""
    if hasattr(m, "drive"):
        return ACKERMANN
    if hasattr(m, "lateral") and hasattr(m, "longitudinal"):
        return AUTOWARE
    return JOINT_STATE


def _command_values(m, kind: str) -> tuple[int, float, float]:
    """(stamp ns, delta, a) of a decoded command message of ``kind`` (NaN for a missing value)."""
    if kind != JOINT_STATE:
        f = message_fields(m, kind)
        delta = f["steering_angle"] if kind == ACKERMANN else f["steering_tire_angle"]
        return int(f["stamp_ns"]), float(delta), float(f["acceleration"])
    names, pos = list(m.name), list(m.position)

    def get(name, fallback):
        if name in names and names.index(name) < len(pos):
            return float(pos[names.index(name)])
        if not names and len(pos) == 2:
            return float(pos[fallback])
        return math.nan
    return _stamp_ns(m.header), get(T.STEERING_NAME, 0), get(T.ACCEL_NAME, 1)


def run_origin(msgs: dict) -> int | None:
    """The run's time origin [ns]: vehicle/start's stamp, else the first vehicle/state stamp."""
    start = msgs.get(START) or []
    if start:
        return _stamp_ns(start[-1][1])
    states = msgs.get(T.STATE) or []
    if states:
        return min(_stamp_ns(m.header) for _, m in states)
    return None


def load_run(bag_dir, *, require=(T.STATE, T.COMMAND)) -> Run:
    """The run contract's topics as numpy arrays (see :class:`Run`), relative to the origin."""
    bag_dir = pathlib.Path(bag_dir)
    msgs = read_bag(bag_dir, require=require)
    from .contract import bag_topic
    present = list(msgs)
    for name in (T.STATE, T.COMMAND, T.DIAGNOSTICS, T.FULL_PATH, START):  # contract names too
        real = bag_topic(present, name)
        if name not in msgs and real in msgs:
            msgs[name] = msgs[real]
    t0 = run_origin(msgs)
    if t0 is None:
        firsts = [items[0][0] for items in msgs.values() if items]
        t0 = min(firsts) if firsts else 0

    def rel(ns_list):
        return (np.asarray(ns_list, dtype=np.int64) - t0) / NS

    st = msgs.get(T.STATE, [])
    log = [t for t, _ in st]
    sns = [_stamp_ns(m.header) for _, m in st]
    state = StateSeries(
        t=rel(log), log_ns=np.asarray(log, dtype=np.int64),
        stamp=rel(sns), stamp_ns=np.asarray(sns, dtype=np.int64),
        vx=np.array([m.twist.twist.linear.x for _, m in st], dtype=float),
        vy=np.array([m.twist.twist.linear.y for _, m in st], dtype=float),
        yaw=np.array([_yaw(m.pose.pose.orientation) for _, m in st], dtype=float),
        yaw_rate=np.array([m.twist.twist.angular.z for _, m in st], dtype=float),
        x=np.array([m.pose.pose.position.x for _, m in st], dtype=float),
        y=np.array([m.pose.pose.position.y for _, m in st], dtype=float))

    cm = msgs.get(T.COMMAND, [])
    kinds = {_command_type(m) for _, m in cm}
    if len(kinds) > 1:
        raise BagError(f"bag {bag_dir}: {T.COMMAND} mixes command types ({', '.join(sorted(kinds))})")
    kind = kinds.pop() if kinds else JOINT_STATE
    values = [_command_values(m, kind) for _, m in cm]
    log = [t for t, _ in cm]
    cns = [v[0] for v in values]
    command = CommandSeries(t=rel(log), log_ns=np.asarray(log, dtype=np.int64), stamp=rel(cns),
                            stamp_ns=np.asarray(cns, dtype=np.int64),
                            delta=np.array([v[1] for v in values], dtype=float),
                            a=np.array([v[2] for v in values], dtype=float), command_type=kind)

    diags = []
    # the controller's status (/diagnostics) and, in newer bags, its per-step figures (controller/debug)
    debug_topic = "/" + (getattr(T, "DEBUG", None) or "controller/debug").lstrip("/")
    for t, m in sorted(msgs.get(T.DIAGNOSTICS, []) + msgs.get(debug_topic, []), key=lambda tm: tm[0]):
        for s in m.status:
            level = s.level if isinstance(s.level, int) else int.from_bytes(bytes(s.level), "little")
            diags.append(DiagnosticSample(t=(t - t0) / NS, name=s.name, level=int(level),
                                          message=s.message,
                                          values={kv.key: kv.value for kv in s.values}))
    full = msgs.get(T.FULL_PATH, [])
    full_path = _path(full[-1][1], (full[-1][0] - t0) / NS) if full else None
    return Run(path=bag_dir, t0_ns=t0, counts={k: len(v) for k, v in msgs.items()},
               state=state, command=command, diagnostics=diags, full_path=full_path,
               messages=msgs)
