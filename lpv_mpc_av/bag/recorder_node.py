"""The ``recorder`` node: record topics to a rosbag2/MCAP bag, bytes unchanged.

    recorder --output DIR [--topics T ...| --all] [--metadata-version 8|9]
             [--ros-args -p use_sim_time:=true]

Subscriptions are raw (serialized CDR) with a deep history. As rosbag2 does, each message's log
time is its receive time (the node clock when use_sim_time, else the DDS receive timestamp) and
its publish time the publisher's send time (the DDS source timestamp). Topic names are resolved
against the recorder's namespace (``--ros-args -r __ns:=/car1`` records /car1/vehicle/state ...).
The run contract's topics (av_foundation.ros.topics) are subscribed at start-up with the contract's
QoS (reliable; transient local for the latched topics: reference/full_path, reference/path,
vehicle/start, so that what was published before the recorder was up is still delivered), so
nothing published after the recorder is up is missed; their bag channels are registered when the
first publisher is seen, with that publisher's offered QoS (a best-effort publisher gets a matching
subscription then). Other topics (``--all``, or not in the contract) are subscribed once a
publisher is seen, with the QoS that matches every publisher (reliable / transient local only when
all publishers are). With ``--ready-file PATH`` the recorder writes PATH once its start-up
subscriptions exist. Callbacks only queue; a writer thread appends to the bag and closes chunks by
size and by age (``--chunk-duration``, default 0.25 s), so a SIGKILL loses at most the last chunk
duration plus one writer period (20 ms) of messages; every completed chunk stays readable
(``lpv-mpc bag repair`` restores metadata.yaml and the summary). SIGINT, SIGTERM and the end of
``--duration`` drain what DDS already delivered, then close the bag properly; the node runs
through the package's one life cycle (:func:`av_foundation.ros.runtime.run_node`).
"""
from __future__ import annotations

import argparse
import collections
import datetime
import functools
import sys
import struct
import threading
import time
from collections import Counter

from rclpy.node import Node

from av_foundation.ros import topics as T
from av_foundation.ros.runtime import EXECUTORS, EXIT_OK, EXIT_RUNTIME
from av_foundation.ros.topics import ALL_EXCLUDED, DEFAULT_TOPICS, TOPIC_TYPES
from .errors import BagError, UnknownMessageTypeError

DEFAULT_DEPTH = 2000
DEFAULT_CHUNK_DURATION_S = 0.25


def default_output() -> str:
    return datetime.datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", default=None,
                        help="bag directory to create (default: rosbag2_<date>-<time>)")
    parser.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                        help="topics to record (default: the run contract: "
                             + " ".join(DEFAULT_TOPICS) + ")")
    parser.add_argument("-a", "--all", action="store_true",
                        help="record every topic discovered (except /rosout, /parameter_events)")
    parser.add_argument("--metadata-version", type=int, choices=(8, 9), default=None,
                        help="rosbag2 metadata version: 9 (default, Jazzy+) or 8 (Humble/Iron readers)")
    parser.add_argument("--qos-depth", type=int, default=None,
                        help=f"subscription history depth (default {DEFAULT_DEPTH})")
    parser.add_argument("--discovery-period", type=float, default=None,
                        help="seconds between looks for new publishers (default 0.2)")
    parser.add_argument("--chunk-size", type=int, default=None,
                        help="MCAP chunk size in bytes before a chunk is closed (default 256 KiB)")
    parser.add_argument("--chunk-duration", "--flush-interval", dest="chunk_duration", type=float,
                        default=None,
                        help="close the open chunk after this many seconds (default 0.25); a "
                             "SIGKILL loses at most this much (+ 20 ms) of the recording")
    parser.add_argument("--duration", type=float, default=None,
                        help="stop after this many wall-clock seconds")
    parser.add_argument("--use-sim-time", action="store_true",
                        help="stamp with /clock (same as --ros-args -p use_sim_time:=true)")
    parser.add_argument("--executor", choices=EXECUTORS, default="events",
                        help="rclpy executor (default: events, the fastest; where it is missing, "
                             "single). Kilted's EventsExecutor cannot call callbacks that take "
                             "message info (SystemError), so with it publish_time = log time; "
                             "single/multi store the publisher's source timestamp")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing bag directory")
    parser.add_argument("--type", action="append", default=[], metavar="TOPIC=TYPE",
                        help="the message type a contract topic is published with, when not the contract's "
                             "(e.g. /control/command=ackermann_msgs/msg/AckermannDriveStamped): subscribed "
                             "with it at start-up")
    parser.add_argument("--ready-file", default=None, metavar="PATH",
                        help="write PATH once the start-up subscriptions exist (for scripts that start "
                             "the publishers after the recorder)")


class RecorderNode(Node):
    """The recorder: subscriptions, a queue and the writer thread that appends to the bag."""

    WRITE_PERIOD_S = 0.02

    def __init__(self, writer, *, topics=None, record_all=False, depth=DEFAULT_DEPTH,
                 discovery_period=0.2, ready_file=None, message_info=True, context=None,
                 parameter_overrides=None, type_overrides=None, duration=None, stop=None, output=""):
        super().__init__("recorder", context=context, parameter_overrides=parameter_overrides or [])
        self.writer = writer
        self.exit_code = None  # the life cycle spins until it is set: 0 after ``duration``, 1 on a write error
        self.stop, self.output = stop, output
        # the contract's types, with --type overrides (a command type other than JointState)
        self.contract = {self.resolve(n): t for n, t in {**TOPIC_TYPES, **(type_overrides or {})}.items()}
        self.latched = {self.resolve(n) for n in T.LATCHED}
        self.topics = [self.resolve(t) for t in (topics if topics is not None else TOPIC_TYPES)]
        self.record_all = record_all
        self.depth = depth
        self.message_info = message_info
        self.subs = {}
        self.early: dict[str, tuple[str, object]] = {}  # topic -> (type, subscription QoS): not registered yet
        self.registered: set[str] = set()
        self.pending: dict[str, list] = collections.defaultdict(list)  # messages of unregistered topics
        self._reg_lock = threading.Lock()
        self.failed: set[str] = set()
        self.received = Counter()
        self.queue: collections.deque = collections.deque()
        self._stop_writer = threading.Event()
        self._clock = self.get_clock()
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._clock_topic = self.resolve("/clock")
        self._preclock: list = []  # (topic, data, publish time) received before the first /clock
        self.last_receive = time.monotonic()
        self.write_error: BaseException | None = None
        self._thread = threading.Thread(target=self._write_loop, name="bag-writer", daemon=True)
        self._thread.start()
        if not record_all:
            self.subscribe_contract()
        self.discover()
        if ready_file:
            import pathlib
            pathlib.Path(ready_file).write_text(" ".join(sorted(self.subs)) + "\n")
        # Steady clock: with use_sim_time a ROS-time timer would wait for the first /clock,
        # which only flows once discovery has subscribed to it.
        from rclpy.clock import Clock, ClockType
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.timer = self.create_timer(discovery_period, self.discover, clock=steady)
        if duration:
            self.stop_timer = self.create_timer(duration, self._duration_over, clock=steady)

    def _duration_over(self):
        self.stop_timer.cancel()
        if self.exit_code is None:
            self.exit_code = EXIT_OK

    def resolve(self, name: str) -> str:
        """A topic name resolved against the node's namespace (and remappings)."""
        try:
            return self.resolve_topic_name(name)
        except Exception:  # noqa: BLE001 - an invalid name: recorded as given, errors later
            return name if name.startswith("/") else "/" + name

    def _subscribe(self, cls, topic, qos):
        cb = functools.partial(self._on_message_info if self.message_info else self._on_message, topic)
        return self.create_subscription(cls, topic, cb, qos, raw=True)

    # --- discovery -----------------------------------------------------------------------
    def subscribe_contract(self) -> None:
        """Subscribe the contract's topics now, before any publisher exists."""
        from .qos import QosProfile
        from .rosutil import message_class
        for topic in self.topics:
            msgtype = self.contract.get(topic)
            if msgtype is None:
                continue
            request = QosProfile(history="keep_last", depth=self.depth, reliability="reliable",
                                 durability="transient_local" if topic in self.latched else "volatile")
            try:
                cls = message_class(msgtype)
            except (UnknownMessageTypeError, BagError) as exc:
                self.get_logger().error(f"not recording {topic}: {exc}")
                self.failed.add(topic)
                continue
            self.subs[topic] = self._subscribe(cls, topic, request.to_rclpy())
            self.early[topic] = (msgtype, request)

    def candidates(self) -> list[str]:
        if self.record_all:
            return sorted(name for name, _types in self.get_topic_names_and_types()
                          if name not in ALL_EXCLUDED)
        return self.topics

    def _register(self, topic, msgtype, offers, type_hash="") -> None:
        self.writer.add_topic(topic, msgtype, offers, type_hash=type_hash or None)
        with self._reg_lock:
            self.registered.add(topic)

    def discover(self) -> None:
        from .qos import QosProfile, adapt_request_to_offers
        from .rosutil import message_class
        for topic in self.candidates():
            if topic in self.failed or (topic in self.subs and topic not in self.early):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            infos = [i for i in infos if not (i.node_name == self.get_name()
                                              and i.node_namespace == self.get_namespace())]
            if not infos:
                continue
            log = self.get_logger()
            types = sorted({i.topic_type for i in infos})
            if len(types) > 1:
                log.error(f"not recording {topic}: publishers disagree on its type ({', '.join(types)})")
                self.failed.add(topic)
                continue
            msgtype = types[0]
            expected = self.contract.get(topic)
            if expected and expected != msgtype and not self.record_all:
                log.warning(f"{topic} is published as {msgtype}, the run contract says {expected}; "
                            "recording what is published")
            offers = [QosProfile.from_rclpy(i.qos_profile) for i in infos]
            request = adapt_request_to_offers(offers, self.depth)
            early = self.early.pop(topic, None)
            if early is not None and early[0] == msgtype and \
                    (request.reliability, request.durability) == (early[1].reliability, early[1].durability):
                # the start-up subscription matches the publishers: keep it (nothing missed)
                try:
                    self._register(topic, msgtype, offers, str(infos[0].topic_type_hash))
                except (UnknownMessageTypeError, BagError) as exc:
                    log.error(f"not recording {topic}: {exc}")
                    self.failed.add(topic)
                    continue
                log.info(f"recording {topic} [{msgtype}] reliability={request.reliability} "
                         f"durability={request.durability} depth={request.depth} (subscribed at start-up)")
                continue
            if early is not None:  # the publishers need another QoS (or type): resubscribe
                self.destroy_subscription(self.subs.pop(topic))
                with self._reg_lock:
                    stale = self.pending.pop(topic, [])
                if stale:
                    log.warning(f"{topic}: dropped {len(stale)} messages received before its publisher's "
                                f"QoS or type was known")
            try:
                cls = message_class(msgtype)
            except (UnknownMessageTypeError, BagError) as exc:
                log.error(f"not recording {topic}: {exc}")
                self.failed.add(topic)
                continue
            try:
                sub = self._subscribe(cls, topic, request.to_rclpy())
            except Exception as exc:  # noqa: BLE001 - rclpy raises RCLError
                # a start-up subscription of another type is destroyed only once this callback
                # returns (rclpy defers it while the executor holds it): try again next period
                log.warning(f"{topic}: cannot subscribe as {msgtype} yet ({exc}); retrying",
                            throttle_duration_sec=1.0)
                continue
            try:
                self._register(topic, msgtype, offers, str(infos[0].topic_type_hash))
            except (UnknownMessageTypeError, BagError) as exc:
                self.destroy_subscription(sub)
                log.error(f"not recording {topic}: {exc}")
                self.failed.add(topic)
                continue
            self.subs[topic] = sub
            log.info(f"recording {topic} [{msgtype}] reliability={request.reliability} "
                     f"durability={request.durability} depth={request.depth}")

    def register_leftovers(self) -> None:
        """At close: topics that got messages but whose publisher was never seen (it left before
        discovery) are registered with the contract's type and no offered QoS."""
        for topic, (msgtype, _request) in list(self.early.items()):
            with self._reg_lock:
                has = bool(self.pending.get(topic))
            if has:
                try:
                    self._register(topic, msgtype, [])
                except BagError as exc:
                    self.get_logger().error(f"{topic}: {exc}")

    # --- data path -----------------------------------------------------------------------
    def _stamp_ns(self) -> int:
        # The node clock; without use_sim_time ROS time is system time, read more cheaply.
        if self._sim_time:
            return self._clock.now().nanoseconds
        return time.time_ns()

    def _enqueue(self, topic, t, data, pub):
        if t == 0 and self._sim_time:
            # no /clock yet (lock-step runs start at a wall-clock origin, not at 0): a /clock
            # message is stamped with its own time; anything else with the node clock once it is set
            if topic == self._clock_topic and len(data) >= 12:
                sec, nsec = struct.unpack_from("<iI", data, 4)
                t = sec * 1_000_000_000 + nsec
            else:
                self._preclock.append((topic, data, pub))
                return
        if self._preclock:
            self.queue.extend((tp, t, d, p) for tp, d, p in self._preclock)
            self._preclock.clear()
        self.queue.append((topic, t, data, pub))

    def _on_message(self, topic, data):
        self._enqueue(topic, self._stamp_ns(), data, 0)
        self.received[topic] += 1
        self.last_receive = time.monotonic()

    def _on_message_info(self, topic, data, info):
        # rosbag2's rule: log time = node clock with sim time, else the DDS receive time;
        # publish time = the publisher's source timestamp
        if self._sim_time:
            t = self._clock.now().nanoseconds
        else:
            t = info.get("received_timestamp") or time.time_ns()
        self._enqueue(topic, t, data, info.get("source_timestamp") or 0)
        self.received[topic] += 1
        self.last_receive = time.monotonic()

    def _write_loop(self):
        """Drain the queue every ``WRITE_PERIOD_S`` (batching keeps thread wake-ups and GIL
        hand-overs off the per-message path), closing chunks by age in between. Messages of topics
        whose channel is not registered yet wait in ``pending`` (in arrival order)."""
        writer = self.writer
        q = self.queue
        popleft = q.popleft
        while True:
            stopping = self._stop_writer.wait(self.WRITE_PERIOD_S)
            try:
                with self._reg_lock:
                    registered = set(self.registered)
                    ready = [t for t in self.pending if t in registered]
                    backlog = [m for t in ready for m in self.pending.pop(t)]
                for item in backlog:
                    writer.write(*item)
                while q:
                    item = popleft()
                    if item[0] in registered:
                        writer.write(*item)
                    else:
                        with self._reg_lock:
                            if item[0] in self.registered:
                                registered.add(item[0])
                                writer.write(*item)
                            else:
                                self.pending[item[0]].append(item)
                writer.maybe_flush()
            except Exception as exc:  # noqa: BLE001 - reported at close
                self.write_error = exc
                self.exit_code = EXIT_RUNTIME  # ends the spin loop
                return
            if stopping and not q:
                with self._reg_lock:
                    if any(t in self.registered for t in self.pending):
                        continue
                return

    def drain(self, executor, quiet_s=0.3, max_s=3.0):
        """Take what DDS has already delivered: spin until quiet for ``quiet_s``."""
        t_end = time.monotonic() + max_s
        while time.monotonic() < t_end and time.monotonic() - self.last_receive < quiet_s:
            executor.spin_once(timeout_sec=0.05)

    def close(self):
        """Close the bag (registering what was seen since the last discovery) and log what was
        recorded; a write error sets ``exit_code`` to EXIT_RUNTIME. Returns the bag's metadata."""
        self.discover()  # register channels of publishers seen since the last discovery tick
        for sub in self.subs.values():
            self.destroy_subscription(sub)
        self.register_leftovers()
        self.queue.extend((tp, 0, d, p) for tp, d, p in self._preclock)  # never got a clock
        self._preclock.clear()
        self._stop_writer.set()
        self._thread.join(timeout=60)
        md = self.writer.close()
        log = self.get_logger()
        signal_name = self.stop.signal_name if self.stop is not None else None
        log.info(f"bag closed: {self.output} ({md.message_count} messages written, "
                 f"{sum(self.received.values())} received{', stopped by ' + signal_name if signal_name else ''})")
        for topic in sorted(set(self.received) | set(self.subs)):
            log.info(f"  {topic}: {self.received.get(topic, 0)} received, {md.counts().get(topic, 0)} written")
        if self.write_error is not None:
            print(f"recorder: error: writing failed: {self.write_error}", file=sys.stderr)
            self.exit_code = EXIT_RUNTIME
        return md


def _param(node, name, default, cli_value):
    """CLI value if given, else the ROS parameter (declared with ``default``)."""
    value = node.declare_parameter(name, default).value
    return cli_value if cli_value is not None else value


def recorder_factory(args, message_info: bool):
    """``factory(context, stop)`` for :func:`av_foundation.ros.runtime.run_node`: the parameters
    (a CLI option, else the ROS parameter of that name), the bag writer, the RecorderNode."""
    from rclpy.parameter import Parameter

    from lpv_mpc_av.procs import ros_distro  # ROS_DISTRO, or told by the installed rclpy
    from .metadata import DEFAULT_DISTRO
    from .writer import BagWriter

    def build(context, stop):
        overrides = [Parameter("use_sim_time", Parameter.Type.BOOL, True)] if args.use_sim_time else []
        # the parameters are read before the bag exists: a throw-away node holds them
        pnode = Node("recorder", context=context, parameter_overrides=overrides)
        try:
            output = _param(pnode, "output", "", args.output) or default_output()
            topics = _param(pnode, "topics", list(TOPIC_TYPES), args.topics)
            record_all = bool(_param(pnode, "all", False, True if args.all else None))
            version = int(_param(pnode, "metadata_version", 9, args.metadata_version))
            depth = int(_param(pnode, "qos_depth", DEFAULT_DEPTH, args.qos_depth))
            period = float(_param(pnode, "discovery_period", 0.2, args.discovery_period))
            chunk = int(_param(pnode, "chunk_size", 256 * 1024, args.chunk_size))
            chunk_s = float(_param(pnode, "chunk_duration", DEFAULT_CHUNK_DURATION_S, args.chunk_duration))
            sim = bool(pnode.get_parameter("use_sim_time").value)
            if chunk_s <= 0:
                raise BagError(f"chunk_duration must be positive, not {chunk_s}")
        finally:
            pnode.destroy_node()
        writer = BagWriter(output, version=version, chunk_size=chunk, flush_interval_s=chunk_s,
                           overwrite=args.overwrite, ros_distro=ros_distro() or DEFAULT_DISTRO)
        try:
            recorder = RecorderNode(writer, topics=topics, record_all=record_all, depth=depth,
                                    discovery_period=period, ready_file=args.ready_file,
                                    message_info=message_info, context=context, parameter_overrides=overrides,
                                    type_overrides=dict(t.split("=", 1) for t in args.type if "=" in t),
                                    duration=args.duration, stop=stop, output=output)
        except BaseException:
            writer.close()
            raise
        recorder.get_logger().info(
            f"recording to {output} (metadata v{version}, "
            f"{'all topics' if record_all else ' '.join(recorder.topics)}, "
            f"{'sim' if sim else 'system'} time, chunks of {chunk_s:g} s, publish time "
            f"{'from the source timestamp' if message_info else '= log time (events executor)'})")
        return recorder
    return build


def run(args, rclpy_argv=None) -> int:
    """Record until SIGINT/SIGTERM or ``--duration``, through the package's one life cycle; then
    drain what DDS already delivered and close the bag. Exit status: 0, 1 when writing failed,
    a BagError's own code (the bag cannot be created, a bad option)."""
    from av_foundation.ros.runtime import resolve_executor, run_node
    kind = resolve_executor(args.executor)
    try:
        return run_node("recorder", rclpy_argv or ["recorder"], recorder_factory(args, message_info=kind != "events"),
                        executor=kind, period=0.1, passthrough=(BagError,))
    except BagError as exc:
        print(f"recorder: error: {exc}", file=sys.stderr)
        return exc.exit_code


def main(argv=None) -> int:
    from av_foundation.ros.runtime import executable_main
    return executable_main("recorder", __doc__, configure_parser, run, argv)


if __name__ == "__main__":
    sys.exit(main())
