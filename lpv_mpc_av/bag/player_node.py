"""The ``player`` node and ``lpv-mpc play DIR``: publish a recorded bag back into ROS.

    player DIR [--rate R] [--loop] [--start-offset S] [--topics T ...] [--remap FROM:=TO ...]
               [--clock [HZ]] [--delay S] [--wait-for-subscribers S] [--hold S]

Messages are published as the recorded CDR bytes on publishers of the recorded type, with the
recorded QoS (latched topics are re-latched: transient local, depth 1). Timing follows the
bag's log times divided by ``--rate``. ``--clock`` publishes /clock from bag time (default
100 Hz) so that nodes with use_sim_time follow the replay (a recorded /clock is then not
replayed). A tqdm progress line goes to stderr.

The bag is checked (every chunk decompressed and CRC-checked) before anything is published: a
damaged bag is refused with one line naming the first damaged chunk and its byte offset, or, with
``--skip-damaged``, played without the damaged chunks (from the damage-tolerant scan).
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import threading
import time

from rclpy.node import Node

from .errors import BagCorruptError, BagError, BagNotFoundError, MissingTopicsError
from .mcapscan import scan_mcap
from av_foundation.ros.topics import CLOCK

NS = 1_000_000_000


def _remap(text: str) -> tuple[str, str]:
    if ":=" not in text:
        raise argparse.ArgumentTypeError(f"remap {text!r} is not FROM:=TO")
    a, b = text.split(":=", 1)
    if not a or not b:
        raise argparse.ArgumentTypeError(f"remap {text!r} is not FROM:=TO")
    return a, b


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory (metadata.yaml + .mcap)")
    parser.add_argument("-r", "--rate", type=float, default=1.0,
                        help="playback speed factor (default 1.0)")
    parser.add_argument("-l", "--loop", action="store_true", help="play the bag again and again")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="SECONDS",
                        help="start this many seconds into the bag (latched topics still get "
                             "their last earlier message)")
    parser.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                        help="only these topics (default: all)")
    parser.add_argument("--remap", nargs="+", type=_remap, default=[], metavar="FROM:=TO",
                        help="publish topic FROM as TO")
    parser.add_argument("--clock", nargs="?", type=float, const=100.0, default=None,
                        metavar="HZ", help="publish /clock from bag time (default 100 Hz)")
    parser.add_argument("--delay", type=float, default=0.0, metavar="SECONDS",
                        help="wait this long after creating the publishers (discovery)")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="SECONDS",
                        help="wait up to this long until every publisher has a subscriber")
    parser.add_argument("--hold", type=float, default=0.0, metavar="SECONDS",
                        help="stay up this long after the last message (latched topics stay "
                             "available to late subscribers; /clock stays at the bag's end)")
    parser.add_argument("--qos-depth", type=int, default=None,
                        help="publisher depth (default: 1 for latched topics, 10 otherwise)")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm progress line")
    parser.add_argument("--duration", type=float, default=None,
                        help="stop after this many wall-clock seconds")
    parser.add_argument("--skip-damaged", action="store_true",
                        help="play every intact chunk of a damaged bag (default: refuse it, naming "
                             "the damaged chunk and its byte offset, before publishing anything)")


class _ClockThread(threading.Thread):
    """Publishes /clock = bag time at ``hz`` while playing."""

    def __init__(self, publisher, hz: float):
        super().__init__(name="clock", daemon=True)
        from rosgraph_msgs.msg import Clock
        self.pub = publisher
        self.period = 1.0 / max(1e-3, hz)
        self.msg = Clock()
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.anchor = None  # (wall monotonic, bag ns, rate)

    def set_anchor(self, wall: float, bag_ns: int, rate: float):
        with self.lock:
            self.anchor = (wall, bag_ns, rate)

    def now_ns(self) -> int | None:
        with self.lock:
            if self.anchor is None:
                return None
            wall, bag_ns, rate = self.anchor
        return bag_ns + int((time.monotonic() - wall) * rate * NS)

    def run(self):
        next_t = time.monotonic()
        while not self.stop.is_set():
            ns = self.now_ns()
            if ns is not None:
                self.msg.clock.sec, self.msg.clock.nanosec = divmod(max(0, ns), NS)
                self.pub.publish(self.msg)
            next_t += self.period
            self.stop.wait(max(0.0, next_t - time.monotonic()))


def run(args, rclpy_argv=None) -> int:
    try:
        return _run(args, rclpy_argv)
    except BagError as exc:
        print(f"player: error: {exc}", file=sys.stderr)
        return exc.exit_code


# --- message sources ---------------------------------------------------------------------
class _Conn:
    """A topic of the bag: name, type, count and the recorded offered QoS (our QosProfile)."""

    def __init__(self, topic, msgtype, msgcount, offers, key):
        self.topic, self.msgtype, self.msgcount, self.offers, self.key = \
            topic, msgtype, msgcount, offers, key


class RosbagsSource:
    """The bag through rosbags' AnyReader (streaming, log-time order). A damaged chunk met
    while playing becomes one BagCorruptError naming the chunk and its byte offset."""

    def __init__(self, bag_dir):
        from .reader import open_bag
        self.bag_dir = bag_dir
        self._cm = open_bag(bag_dir)
        self.reader = self._cm.__enter__()
        offers = lambda c: _from_rosbags_qos(  # noqa: E731
            [] if c.ext is None else list(getattr(c.ext, "offered_qos_profiles", []) or []))
        self.connections = [_Conn(c.topic, c.msgtype, c.msgcount, offers(c), c)
                            for c in self.reader.connections]
        self.start_time, self.end_time = self.reader.start_time, self.reader.end_time

    def messages(self, conns):
        by_key = {id(c.key): c for c in conns}
        it = self.reader.messages(connections=[c.key for c in conns])
        while True:
            try:
                conn, t, raw = next(it)
            except StopIteration:
                return
            except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds
                from .reader import _diagnose
                err = exc if isinstance(exc, BagError) else _diagnose(pathlib.Path(self.bag_dir), exc)
                raise BagCorruptError(f"{err} (after part of the bag was published; "
                                      "--skip-damaged plays the readable rest)") from None
            yield by_key[id(conn)], t, raw

    def close(self):
        self._cm.__exit__(None, None, None)


class ScanSource:
    """The bag through the damage-tolerant scan (``--skip-damaged``): every message of every
    intact chunk, in log-time order (held in memory); damaged chunks are skipped with a warning."""

    def __init__(self, bag_dir, scan=None):
        from .qos import parse_profiles
        from .tools import find_mcap
        items = []
        self.scan = scan_mcap(find_mcap(bag_dir), validate_crcs=True, strict=False,
                              on_message=lambda ch, m: items.append((m.log_time, ch.id, bytes(m.data))))
        items.sort(key=lambda x: x[0])
        self.items = items
        self.connections = []
        for cid, ch in sorted(self.scan.channels.items()):
            schema = self.scan.schemas.get(ch.schema_id)
            try:
                offers = parse_profiles(ch.metadata.get("offered_qos_profiles", ""))
            except ValueError:
                offers = []
            self.connections.append(_Conn(ch.topic, schema.name if schema else "", self.scan.counts.get(cid, 0),
                                          offers, cid))
        self.start_time = items[0][0] if items else 0
        self.end_time = items[-1][0] if items else 0

    def messages(self, conns):
        by_key = {c.key: c for c in conns}
        for t, cid, raw in self.items:
            c = by_key.get(cid)
            if c is not None:
                yield c, t, raw

    def close(self):
        pass


def damage_summary(scan) -> str | None:
    """One line naming the first damaged chunk (number and byte offset), or the first problem."""
    if scan.bad_chunks:
        off, reason, number = scan.bad_chunks[0]
        more = f" (and {len(scan.bad_chunks) - 1} more)" if len(scan.bad_chunks) > 1 else ""
        return f"damaged chunk {number} at byte {off}: {reason}{more}"
    if scan.problem and not scan.complete:
        return f"{scan.problem} at byte {scan.problem_offset}"
    return None


def open_source(bag_dir, skip_damaged: bool, log=None):
    """Check the bag before anything is published; the source to play it from."""
    from .tools import find_mcap
    bag = pathlib.Path(bag_dir)
    if not bag.exists():
        raise BagNotFoundError(f"no bag at {bag}")
    mcap = find_mcap(bag)
    scan = scan_mcap(mcap, validate_crcs=True, strict=False)
    what = damage_summary(scan)
    if what is None:
        return RosbagsSource(bag)
    if not skip_damaged:
        raise BagCorruptError(f"bag {bag}: {mcap.name}: {what}; nothing published "
                              "(--skip-damaged plays every intact chunk; `lpv-mpc bag repair` "
                              "fixes the bag)", path=mcap, offset=scan.problem_offset)
    src = ScanSource(bag)
    if log is not None:
        log.warning(f"{mcap.name}: {what}; playing the {src.scan.message_count} messages of the "
                    f"{src.scan.chunks} intact chunks ({len(src.scan.bad_chunks)} skipped)")
    return src


# --- the node ----------------------------------------------------------------------------
class PlayerNode(Node):
    """Publishes a bag's messages (recorded CDR bytes) with the recorded QoS and timing."""

    def __init__(self, source, args, context=None):
        super().__init__("player", context=context)
        self.clock_thread = None
        from .qos import adapt_offer_to_recorded
        from .rosutil import message_class
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.source, self.args = source, args
        remaps = dict(args.remap)
        present = {c.topic for c in source.connections}
        if args.topics:
            missing = [t for t in args.topics if t not in present]
            if missing:
                raise MissingTopicsError(f"bag {args.bag} has no topic {', '.join(missing)} "
                                         f"(has: {', '.join(sorted(present))})", missing)
        wanted = set(args.topics) if args.topics else present
        if args.clock is not None:
            wanted.discard(CLOCK)
        self.conns = [c for c in source.connections if c.topic in wanted]
        if not self.conns:
            raise MissingTopicsError(f"bag {args.bag}: nothing to play", [])
        classes = {c.topic: message_class(c.msgtype) for c in self.conns}
        log = self.get_logger()
        self.pubs, self.latched_topics = {}, set()
        for c in self.conns:
            if c.topic in self.pubs:
                continue
            qos = adapt_offer_to_recorded(c.offers, depth=args.qos_depth)
            out = remaps.get(c.topic, c.topic)
            self.pubs[c.topic] = self.create_publisher(classes[c.topic], out, qos.to_rclpy())
            if qos.latched:
                self.latched_topics.add(c.topic)
            log.info(f"publishing {c.topic}{' as ' + out if out != c.topic else ''} "
                     f"[{c.msgtype}] {qos.reliability}/{qos.durability}")
        if args.clock is not None:
            clock_pub = self.create_publisher(
                Clock, remaps.get(CLOCK, CLOCK), QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            self.clock_thread = _ClockThread(clock_pub, args.clock)
        self.published = 0

    def main_loop(self, _executor, stop) -> None:
        """The life cycle's main loop (:func:`av_foundation.ros.runtime.run_node`): play the bag."""
        self.play(stop)

    def play(self, stop) -> None:
        from rclpy.duration import Duration
        from tqdm import tqdm
        args, source, pubs = self.args, self.source, self.pubs
        log = self.get_logger()
        start_ns, end_ns = source.start_time, source.end_time
        if args.wait_for_subscribers > 0:
            t_end = time.monotonic() + args.wait_for_subscribers
            while (time.monotonic() < t_end and not stop.is_set()
                   and any(p.get_subscription_count() == 0 for p in pubs.values())):
                time.sleep(0.02)
        if args.delay > 0:
            stop.event.wait(args.delay)
        offset_ns = int(args.start_offset * NS)
        t_first = start_ns + offset_ns
        if t_first > end_ns and end_ns > start_ns:
            raise BagError(f"--start-offset {args.start_offset} s is past the end of the bag "
                           f"({(end_ns - start_ns) / NS:.3f} s)")
        total = sum(c.msgcount for c in self.conns)
        bar = tqdm(total=total, unit="msg", file=sys.stderr, mininterval=0.5,
                   disable=args.no_progress, dynamic_ncols=False, ncols=100)
        clock_thread = self.clock_thread
        if clock_thread is not None:
            clock_thread.start()
        wall_stop = time.monotonic() + args.duration if args.duration else None
        t_wall0 = time.monotonic()
        loops = 0
        try:
            while not stop.is_set():
                loops += 1
                latest_latched = {}
                wall0 = time.monotonic()
                if clock_thread is not None:
                    clock_thread.set_anchor(wall0, t_first, args.rate)
                for conn, t, raw in source.messages(self.conns):
                    if stop.is_set() or (wall_stop and time.monotonic() > wall_stop):
                        stop.set()
                        break
                    if t < t_first:
                        if conn.topic in self.latched_topics:
                            latest_latched[conn.topic] = raw
                        bar.update(1)
                        continue
                    if latest_latched:  # re-latch what came before the start offset
                        for topic, data in latest_latched.items():
                            pubs[topic].publish(data)
                            self.published += 1
                        latest_latched = {}
                    target = wall0 + (t - t_first) / NS / args.rate
                    delay = target - time.monotonic()
                    if delay > 0 and stop.event.wait(delay):
                        break
                    pubs[conn.topic].publish(raw)
                    self.published += 1
                    bar.update(1)
                    if bar.n % 200 == 0:
                        bar.set_postfix_str(f"bag t={(t - start_ns) / NS:.2f}s", refresh=False)
                for topic, data in latest_latched.items():
                    pubs[topic].publish(data)
                    self.published += 1
                if not args.loop:
                    break
                bar.reset(total=total)
        finally:
            bar.close()
        if args.hold > 0 and not stop.is_set():
            if clock_thread is not None:
                clock_thread.set_anchor(time.monotonic(), clock_thread.now_ns() or end_ns, 0.0)
            stop.event.wait(args.hold)
        for p in pubs.values():
            p.wait_for_all_acked(Duration(seconds=2))
        elapsed = time.monotonic() - t_wall0
        log.info(f"played {self.published} messages from {args.bag} in {elapsed:.3f} s "
                 f"(rate {args.rate}, {loops} pass{'es' if loops != 1 else ''}"
                 f"{', stopped by ' + stop.signal_name if stop.signal_name else ''})")

    def destroy_node(self):
        if self.clock_thread is not None:
            self.clock_thread.stop.set()
            if self.clock_thread.is_alive():
                self.clock_thread.join(timeout=2)
        return super().destroy_node()


def _run(args, rclpy_argv) -> int:
    from rclpy.logging import get_logger

    from av_foundation.ros.runtime import StopFlag, run_node
    from .rosutil import message_class

    if args.rate <= 0:
        raise BagError(f"--rate must be positive, not {args.rate}")
    stop = StopFlag().install()
    source = open_source(args.bag, args.skip_damaged, log=get_logger("player"))
    try:
        present = {c.topic for c in source.connections}  # fail before ROS starts
        if args.topics:  # run-contract names also in relative spelling (vehicle/state)
            from .contract import bag_topic
            args.topics = [t if t in present else bag_topic(present, t) for t in args.topics]
        missing = [t for t in (args.topics or []) if t not in present]
        if missing:
            raise MissingTopicsError(f"bag {args.bag} has no topic {', '.join(missing)} "
                                     f"(has: {', '.join(sorted(present))})", missing)
        for c in source.connections:
            if not args.topics or c.topic in args.topics:
                message_class(c.msgtype)
        # the package's one life cycle; PlayerNode.main_loop publishes (no executor needed)
        return run_node("player", rclpy_argv or ["player"],
                        lambda context, _stop: PlayerNode(source, args, context=context),
                        executor=None, stop=stop, passthrough=(BagError,))
    finally:
        source.close()


def _from_rosbags_qos(offers):
    """rosbags' Qos tuples -> our QosProfile."""
    from .qos import INFINITE_NS, QosProfile

    def ns(t):
        v = int(t.sec) * NS + int(t.nsec)
        return INFINITE_NS if v >= INFINITE_NS or (t.sec, t.nsec) in ((0x7FFFFFFF, 0xFFFFFFFF),
                                                                      (0x7FFFFFFF, 0x7FFFFFFF)) else v
    out = []
    for q in offers:
        out.append(QosProfile(
            history=q.history.name.lower(), depth=int(q.depth),
            reliability=q.reliability.name.lower(), durability=q.durability.name.lower(),
            deadline_ns=ns(q.deadline), lifespan_ns=ns(q.lifespan),
            liveliness=q.liveliness.name.lower(),
            liveliness_lease_duration_ns=ns(q.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions)))
    return out


def main(argv=None) -> int:
    from av_foundation.ros.runtime import executable_main
    return executable_main("player", __doc__, configure_parser, run, argv)


if __name__ == "__main__":
    sys.exit(main())
