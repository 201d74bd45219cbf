"""A counting subscriber for tests and benchmarks: how many messages arrived, and when.

    python -m lpv_mpc_av.bag.listener /vehicle/state /other=nav_msgs/msg/Odometry \
        --latched /reference/full_path --duration 10 --expect 400

Types default to the run contract's. SIGINT/SIGTERM end it like ``--duration``. Prints one JSON line: per topic the count and the
first/last arrival (wall-clock seconds since the listener started), the header (or Clock)
stamps in ns and the last one in s; exits when every topic reached ``--expect`` or after ``--duration``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from av_foundation.ros.topics import TOPIC_TYPES


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="listener", description=__doc__.splitlines()[0])
    p.add_argument("topics", nargs="*", help="TOPIC or TOPIC=pkg/msg/Type")
    p.add_argument("--latched", nargs="+", default=[], help="subscribe these transient local")
    p.add_argument("--duration", type=float, default=10.0, help="give up after this long")
    p.add_argument("--expect", type=int, default=0, help="stop once each topic has this many")
    p.add_argument("--use-sim-time", action="store_true")
    args = p.parse_args(argv)

    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from av_foundation.ros.runtime import StopFlag
    from .rosutil import message_class

    stop = StopFlag().install()  # SIGINT/SIGTERM: print what arrived, then exit 0
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("bag_listener", parameter_overrides=[
        Parameter("use_sim_time", Parameter.Type.BOOL, bool(args.use_sim_time))])
    t0 = time.monotonic()
    stats = {}
    subs = []
    for spec in list(args.topics) + list(args.latched):
        topic, _, msgtype = spec.partition("=")
        msgtype = msgtype or TOPIC_TYPES.get(topic) or TOPIC_TYPES[topic.lstrip("/")]
        latched = spec in args.latched
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                         else DurabilityPolicy.VOLATILE)
        st = stats[topic] = {"count": 0, "first": None, "last": None, "stamps": []}

        def cb(msg, st=st):
            now = time.monotonic() - t0
            st["count"] += 1
            st["first"] = now if st["first"] is None else st["first"]
            st["last"] = now
            header = getattr(msg, "header", None)
            stamp = header.stamp if header is not None else getattr(msg, "clock", None)
            if stamp is not None:
                st["last_stamp"] = stamp.sec + stamp.nanosec * 1e-9
                if len(st["stamps"]) < 20000:
                    st["stamps"].append(stamp.sec * 1_000_000_000 + stamp.nanosec)
            poses = getattr(msg, "poses", None)
            if poses is not None:
                st["poses"] = len(poses)
        subs.append(node.create_subscription(message_class(msgtype), topic, cb, qos))
    print(json.dumps({"ready": True}), flush=True)
    deadline = t0 + args.duration
    while time.monotonic() < deadline and not stop.is_set():
        rclpy.spin_once(node, timeout_sec=0.05)
        if args.expect and all(s["count"] >= args.expect for s in stats.values()):
            break
    stats["_clock_ns"] = node.get_clock().now().nanoseconds
    print(json.dumps(stats), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
