"""The one life cycle of every executable of the package (imports rclpy lazily): the plant,
reference and controller nodes (through :func:`av_foundation.ros.params.node_main`), the
recorder and the player all run through :func:`run_node`.

:func:`run_node`, in order:

1. SIGINT/SIGTERM set a :class:`StopFlag` that the main loop polls (rclpy's own handlers are
   off, so that a node can drain and close its files before the context goes down);
2. rclpy starts on a context of its own; a malformed ``--ros-args`` is a bad configuration
   (:data:`EXIT_CONFIG`, one line on stderr);
3. ``factory(context, stop)`` builds the node: a :class:`ConfigError` ends the run with one log
   line and EXIT_CONFIG, any other exception with its traceback and :data:`EXIT_RUNTIME`;
4. the executor named by ``executor`` (:data:`EXECUTORS`; chosen by the caller: the nodes'
   ``executor`` parameter, the recorder's ``--executor``) gets the node, and the start-up
   objects are frozen out of the cyclic collector's sight;
5. the main loop: the node's ``main_loop(executor, stop)`` when it has one (the player), else
   spinning until SIGINT/SIGTERM, until the node sets ``exit_code`` or until the context ends;
   an exception escaping a callback is logged with its traceback and ends the node with
   EXIT_RUNTIME;
6. the node's ``drain(executor)`` (after a clean end) and ``close()`` when it has them; ``close``
   may set ``exit_code`` (a failure while closing);
7. the node destroyed and the context shut down.

The exit code is the node's ``exit_code``, else :data:`EXIT_OK`. Exceptions of the types in
``passthrough`` (the bag tools' BagError) propagate to the caller after step 7, which reports
them itself.
"""
from __future__ import annotations

import gc
import signal
import sys
import threading

from av_foundation.exit_codes import EXIT_CONFIG, EXIT_OK, EXIT_RUN_FAILED, EXIT_RUNTIME  # noqa: F401,E402

EXECUTORS = ("single", "multi", "events")


class ConfigError(ValueError):
    """The node's configuration is unusable (unknown scenario, value out of range, ...)."""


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
    """``main()`` of an executable that takes its own options plus ``--ros-args ...``: the options
    parsed, then ``run(args, rclpy_argv)`` (which runs the node through :func:`run_node`)."""
    import argparse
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


def resolve_executor(kind: str) -> str:
    """``kind`` (one of :data:`EXECUTORS`) as it will run: ``events`` is ``single`` where rclpy
    has no EventsExecutor (Jazzy)."""
    if kind not in EXECUTORS:
        raise ConfigError(f"executor {kind!r} is not one of {', '.join(EXECUTORS)}")
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor  # noqa: F401
        except ImportError:
            return "single"
    return kind


def make_executor(kind: str, context):
    """The rclpy executor ``kind`` names (:func:`resolve_executor`) on ``context``."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    kind = resolve_executor(kind)
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == "multi":
        return MultiThreadedExecutor(num_threads=2, context=context)
    return SingleThreadedExecutor(context=context)


def _log_traceback(logger, what: str) -> None:
    import traceback
    logger.error(f"{what}: {traceback.format_exc()}")


def run_node(name: str, rclpy_argv, factory, *, executor="single", stop: StopFlag | None = None,
             period: float = 0.2, passthrough: tuple = ()) -> int:
    """Run one node from start to exit (the steps of the module docstring); returns the exit code.

    ``factory(context, stop)`` builds the node (a Node subclass taking them as its first two
    arguments, or a function). ``executor``: one of :data:`EXECUTORS`, a function of the built
    node that returns one (ConfigError for a bad one), or None for a node whose ``main_loop``
    needs none. ``stop``: a StopFlag the caller installed already (else one is installed here).
    ``period``: the spin loop's timeout [s], so how soon SIGINT/SIGTERM or ``exit_code`` is seen."""
    stop = stop if stop is not None else StopFlag().install()
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    context = rclpy.Context()
    try:
        rclpy.init(args=list(rclpy_argv), context=context, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # malformed --ros-args
        print(f"[{name}] bad command line: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    node = None
    code = EXIT_OK
    try:
        try:
            node = factory(context, stop)
            kind = executor(node) if callable(executor) else executor
            spinner = None if kind is None else make_executor(kind, context)
        except passthrough:
            raise
        except ConfigError as exc:
            from rclpy.logging import get_logger
            get_logger(name).error(f"bad configuration: {exc}")
            return EXIT_CONFIG
        except Exception:  # noqa: BLE001 - one clear log line and a runtime-error exit
            from rclpy.logging import get_logger
            _log_traceback(get_logger(name), "could not start")
            return EXIT_RUNTIME
        if spinner is not None:
            spinner.add_node(node)
        # Start-up objects (rclpy, numpy, numba, the node itself) live as long as the process:
        # move them out of the cyclic collector's sight, so that a full collection scans only
        # what the loop allocates. Otherwise one takes about 30 ms, most of a 50 ms period.
        # No gc.collect() first: the node's subscriptions exist already, and messages arriving
        # during a 30-100 ms collection before the first spin can overflow their queues.
        gc.freeze()
        try:
            main_loop = getattr(node, "main_loop", None)
            if main_loop is not None:
                main_loop(spinner, stop)
            else:
                while not stop.is_set() and getattr(node, "exit_code", None) is None and context.ok():
                    spinner.spin_once(timeout_sec=period)
        except (KeyboardInterrupt, ExternalShutdownException, *passthrough):
            raise
        except Exception:  # noqa: BLE001 - a callback raised: log it, exit with EXIT_RUNTIME
            _log_traceback(node.get_logger(), "unexpected error, shutting down")
            node.exit_code = EXIT_RUNTIME
        code = getattr(node, "exit_code", None)
        if code is None:
            code = EXIT_OK
            if stop.signal_name:
                node.get_logger().info(f"{stop.signal_name}: shutting down")
        if code == EXIT_OK and hasattr(node, "drain"):
            node.drain(spinner)
        if hasattr(node, "close"):
            node.close()
            code = getattr(node, "exit_code", None) or code
    except (KeyboardInterrupt, ExternalShutdownException):
        code = EXIT_OK
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - shutting down anyway
                pass
        try:
            rclpy.try_shutdown(context=context)
        except Exception:  # noqa: BLE001
            pass
    return code
