"""lpv-mpc: LPV-MPC trajectory tracking - simulate, compare, run the ROS 2 nodes, tune, record, analyse.

Each subcommand lives in its own module, which provides ``configure_parser(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs, so ``lpv-mpc sim``
never imports rclpy.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

# subcommand -> (module, one-line help)
SUBCOMMANDS = {
    "sim": ("lpv_mpc_av.sim_cli", "closed-loop simulation without ROS"),
    "compare": ("lpv_mpc_av.compare", "run every controller on a scenario, print a markdown table"),
    "run": ("lpv_mpc_av.ros_run", "run the three ROS 2 nodes in closed loop (optionally recording a bag)"),
    "demo": ("lpv_mpc_av.demo", "the main job: U-shape with lpv and lti through the nodes, with a report"),
    "tune": ("lpv_mpc_av.tune", "PSO tuning of the MPC weights"),
    "report": ("lpv_mpc_av.report", "offline analysis of recorded bags (thesis chapter 5 figures)"),
    "play": ("lpv_mpc_av.bag.player_node", "publish a recorded bag back into ROS"),
    "replay-check": ("lpv_mpc_av.bag.replay_check", "replay a bag into a fresh controller, compare commands"),
    "bag": ("lpv_mpc_av.bag.cli", "bag utilities (info, repair, validate)"),
    "identify": ("lpv_mpc_av.identify", "fit the vehicle model (tyres, inertia, servo, delay) to recorded runs"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lpv-mpc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in SUBCOMMANDS:
        parser = build_parser()
        if argv and argv[0] not in ("-h", "--help"):
            parser.print_usage(sys.stderr)
            print(f"lpv-mpc: error: unknown command {argv[0]!r}", file=sys.stderr)
            return 2
        parser.print_help()
        return 0
    name, rest = argv[0], argv[1:]
    # in-process nodes (play, replay-check's listener): a DDS profile the user set is also put under
    # the variable the installed Fast DDS reads (Jazzy: FASTRTPS_DEFAULT_PROFILES_FILE)
    from lpv_mpc_av.procs import dds_profile_env
    dds_profile_env(os.environ, default=False)
    module = importlib.import_module(SUBCOMMANDS[name][0])
    sub = argparse.ArgumentParser(prog=f"lpv-mpc {name}", description=SUBCOMMANDS[name][1])
    module.configure_parser(sub)
    args = sub.parse_args(rest)
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
