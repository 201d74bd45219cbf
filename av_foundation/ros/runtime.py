"""The life cycle every executable of the package shares (imports rclpy lazily): ROS arguments
split from the program's own, rclpy started without its signal handlers, SIGINT/SIGTERM as a flag
the main loop polls, and the executor."""
from __future__ import annotations

import signal
import threading


def split_ros_args(argv, prog="node"):
    """(our args, argv for rclpy.init): the ``--ros-args ... [--]`` segments go to rclpy, the
    rest to argparse (so that our ``--remap a:=b`` values are not taken as legacy remaps)."""
    ours, ros = [], [prog]
    inside = False
    for tok in argv:
        if tok == "--ros-args":
            inside = True
            ros.append(tok)
        elif inside and tok == "--":
            inside = False
            ros.append(tok)
        elif inside:
            ros.append(tok)
        else:
            ours.append(tok)
    return ours, ros


def executable_main(prog: str, doc: str, configure_parser, run, argv=None) -> int:
    """``main()`` of an executable that takes its own options plus ``--ros-args ...``."""
    import argparse
    import sys
    argv = list(sys.argv[1:] if argv is None else argv)
    ours, rclpy_argv = split_ros_args(argv, prog)
    parser = argparse.ArgumentParser(prog=prog, description=doc.splitlines()[0])
    configure_parser(parser)
    return run(parser.parse_args(ours), rclpy_argv)


class StopFlag:
    """SIGINT/SIGTERM set a flag that the main loop polls (rclpy's own handlers are off,
    so that we can drain and close files before the context goes down)."""

    def __init__(self):
        self.event = threading.Event()
        self.signal_name = None

    def install(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, _frame):
        self.signal_name = signal.Signals(signum).name
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def set(self):
        self.event.set()


def init_rclpy(rclpy_argv):
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    context = rclpy.Context()
    rclpy.init(args=rclpy_argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
    return context


def make_executor(kind: str, context):
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor(context=context)
        except ImportError:
            kind = "single"
    if kind == "multi":
        return MultiThreadedExecutor(num_threads=2, context=context)
    return SingleThreadedExecutor(context=context)
