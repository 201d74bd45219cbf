"""A synthetic run publisher: the run contract's topics with deterministic values.

Used by the bag tests and ``bench/recorder.py`` (and handy to try the recorder and player):

    python -m lpv_mpc_av.bag.synthetic --rate 200 --sim-duration 60 --speed 10 --clock

Step k (sim time t = k / rate) publishes /clock = t (with ``--clock``) and /vehicle/state with
the values of :func:`odom_values`; every ``--slow-every`` steps /control/command, /diagnostics,
/reference/path (transient local) and /controller/predicted_path; /reference/full_path and
vehicle/start once, latched. Sim time
runs ``--speed`` times faster than wall time (0 = as fast as delivery allows). Every
``--ack-every`` messages the publisher waits until the subscribers acknowledged them, so
nothing is dropped on the publisher side. The per-topic counts go to stdout as one JSON line.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

from av_foundation.ros import topics as T

NS = 1_000_000_000
START = "vehicle/start"  # contract item 1 (std_msgs/msg/Header, latched)


def odom_values(k: int, rate: float) -> dict:
    """The state published at step ``k``: what a test expects to read back."""
    t = k / rate
    yaw = math.remainder(0.3 * t, 2 * math.pi)
    return {"t": t, "x": 2.0 * t, "y": math.sin(0.5 * t), "yaw": yaw, "vx": 5.0 + 0.01 * k % 3,
            "vy": 0.1 * math.cos(t), "yaw_rate": 0.3}


def command_values(k: int, rate: float) -> dict:
    t = k / rate
    return {"delta": 0.1 * math.sin(t), "a": 0.5 * math.cos(t)}


def full_path_points(n: int = 50):
    return [(float(i), 0.5 * float(i) ** 0.5, 0.01 * i) for i in range(n)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="synthetic", description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=200.0, help="state rate in sim Hz")
    p.add_argument("--sim-duration", type=float, default=5.0, help="sim seconds to publish")
    p.add_argument("--speed", type=float, default=1.0, help="sim/wall speed factor (0 = max)")
    p.add_argument("--clock", action="store_true", help="publish /clock each step")
    p.add_argument("--slow-every", type=int, default=10,
                   help="steps between command/diagnostics/path messages (0 = none)")
    p.add_argument("--no-full-path", action="store_true", help="do not publish the latched path")
    p.add_argument("--no-start", action="store_true", help="do not publish the latched vehicle/start")
    p.add_argument("--wait-subscribers", type=float, default=10.0,
                   help="seconds to wait for a subscriber on /vehicle/state before publishing")
    p.add_argument("--wait-topics", nargs="+", default=None, metavar="TOPIC",
                   help="topics that must have a subscriber before publishing (default: all "
                        "volatile ones)")
    p.add_argument("--ack-every", type=int, default=0,
                   help="also wait for acks every N steps (slow: acks follow DDS heartbeats)")
    p.add_argument("--ack-timeout", type=float, default=60.0,
                   help="at the end, wait at most this long for every subscriber to acknowledge every sample")
    p.add_argument("--linger", type=float, default=0.0, help="seconds to stay up at the end")
    p.add_argument("--start-file", default=None, metavar="PATH",
                   help="after the subscriber wait, publish only once PATH exists (a test's go: the "
                        "subscriber count also counts readers of other participants in the domain)")
    p.add_argument("--depth", type=int, default=0,
                   help="publisher history depth (default: every message of the run, so that "
                        "no unacknowledged sample is ever overwritten)")
    args = p.parse_args(argv)

    import rclpy
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from rclpy.duration import Duration
    from av_foundation.ros import qos as Q
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    from av_foundation.msg_math import split_ns, sec_to_ns, yaw_to_quat

    rclpy.init()
    node = rclpy.create_node("synthetic_run")
    steps = int(round(args.sim_duration * args.rate))
    depth = args.depth or max(100, steps + 10)
    reliable = Q.profile(T.Qos(depth=depth))
    latched = Q.profile(T.LATCHED_QOS)
    pubs = {T.STATE: node.create_publisher(Odometry, T.STATE, reliable)}
    if args.clock:
        pubs[T.CLOCK] = node.create_publisher(Clock, T.CLOCK, reliable)
    if args.slow_every:
        pubs[T.COMMAND] = node.create_publisher(JointState, T.COMMAND, reliable)
        pubs[T.DIAGNOSTICS] = node.create_publisher(DiagnosticArray, T.DIAGNOSTICS, reliable)
        # as the reference node publishes it: reliable + transient local
        pubs[T.REFERENCE] = node.create_publisher(Path, T.REFERENCE, Q.profile(T.Qos(depth=depth, latched=True)))
        pubs[T.PREDICTED] = node.create_publisher(Path, T.PREDICTED, reliable)
    if not args.no_full_path:
        pubs[T.FULL_PATH] = node.create_publisher(Path, T.FULL_PATH, latched)
    if not args.no_start:
        pubs[START] = node.create_publisher(Header, START, latched)
    counts = {name: 0 for name in pubs}
    resolved = {name: node.resolve_topic_name(name) for name in pubs}

    def stamp(ns):
        s, n = split_ns(ns)
        return Time(sec=s, nanosec=n)

    def path_msg(points, ns):
        m = Path()
        m.header.stamp = stamp(ns)
        m.header.frame_id = "map"
        for x, y, yaw in points:
            ps = PoseStamped()
            ps.header = m.header
            ps.pose.position.x, ps.pose.position.y = x, y
            ps.pose.orientation.z, ps.pose.orientation.w = yaw_to_quat(yaw)
            m.poses.append(ps)
        return m

    def publish(topic, msg):
        pubs[topic].publish(msg)
        counts[topic] += 1

    if T.FULL_PATH in pubs:
        publish(T.FULL_PATH, path_msg(full_path_points(), 0))
    if START in pubs:  # the plant's time origin, latched (before any subscriber exists)
        publish(START, Header(stamp=stamp(0), frame_id="map"))
    # Wait until every (volatile) topic has a subscriber, e.g. the recorder: what is published
    # before a subscription matched is not delivered to it.
    t_wait = time.monotonic() + args.wait_subscribers
    volatile = [pub for name, pub in pubs.items() if name not in (T.FULL_PATH, START)
                and (args.wait_topics is None or name in args.wait_topics)]
    while (any(pub.get_subscription_count() == 0 for pub in volatile)
           and time.monotonic() < t_wait):
        time.sleep(0.02)
    # matched here is matched on the writer's side; a volatile reader that matches the writer
    # later never gets what was published before: give discovery a moment (not a guarantee)
    time.sleep(0.5)
    if args.start_file:
        import pathlib
        go, t_go = pathlib.Path(args.start_file), time.monotonic() + max(args.wait_subscribers, 1.0)
        while not go.exists() and time.monotonic() < t_go:
            time.sleep(0.02)

    print(json.dumps({"started": True}), flush=True)
    wall0 = time.monotonic()
    odom = Odometry()
    odom.header.frame_id = "map"
    odom.child_frame_id = "base_link"
    clock = Clock()
    for k in range(steps):
        v = odom_values(k, args.rate)
        ns = sec_to_ns(v["t"])
        if args.speed > 0:
            delay = wall0 + v["t"] / args.speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        if args.clock:
            clock.clock = stamp(ns)
            publish(T.CLOCK, clock)
        odom.header.stamp = stamp(ns)
        odom.pose.pose.position.x, odom.pose.pose.position.y = v["x"], v["y"]
        odom.pose.pose.orientation.z, odom.pose.pose.orientation.w = yaw_to_quat(v["yaw"])
        odom.twist.twist.linear.x, odom.twist.twist.linear.y = v["vx"], v["vy"]
        odom.twist.twist.angular.z = v["yaw_rate"]
        publish(T.STATE, odom)
        if args.slow_every and k % args.slow_every == 0:
            c = command_values(k, args.rate)
            js = JointState()
            js.header.stamp = stamp(ns)
            js.name = [T.STEERING_NAME, T.ACCEL_NAME]
            js.position = [c["delta"], c["a"]]
            publish(T.COMMAND, js)
            da = DiagnosticArray()
            da.header.stamp = stamp(ns)
            da.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name="controller",
                                          message="ok", hardware_id="sim",
                                          values=[KeyValue(key="solve_ms", value=f"{1 + k % 7}"),
                                                  KeyValue(key="step", value=str(k))])]
            publish(T.DIAGNOSTICS, da)
            ref = [(v["x"] + i, v["y"], v["yaw"]) for i in range(10)]
            publish(T.REFERENCE, path_msg(ref, ns))
            publish(T.PREDICTED, path_msg(ref[:5], ns))
        if args.ack_every and (k + 1) % args.ack_every == 0:
            for pub in pubs.values():
                pub.wait_for_all_acked(Duration(seconds=5))
    wall = time.monotonic() - wall0
    print(json.dumps({"finished": True, "publish_s": wall}), flush=True)
    # every sample acknowledged before exiting: a reader that matched late (discovery is not
    # symmetric; a loaded machine) is still repaired from the history, which goes with the process.
    # Bounded; returns at once when all is acknowledged.
    acked = all([pub.wait_for_all_acked(Duration(seconds=args.ack_timeout)) for pub in pubs.values()])
    print(json.dumps({"published": {resolved[k]: v for k, v in counts.items()}, "wall_s": wall,
                      "steps": steps, "acked": acked}), flush=True)
    if args.linger > 0:
        time.sleep(args.linger)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
