"""``lpv-mpc bag info|validate|repair DIR``: offline bag utilities (no ROS needed).

Every problem with a bag is reported as one line on stderr and a non-zero exit code.
"""
from __future__ import annotations

import argparse
import sys

from .errors import BagError
from .topics import REQUIRED_TOPICS, resolve


def configure_parser(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bag_command", metavar="ACTION", required=True)
    p = sub.add_parser("info", help="topics, types, message counts and duration")
    p.add_argument("bag", help="bag directory")
    p = sub.add_parser("validate", help="CRC-validating pass over every chunk and record, "
                                        "metadata.yaml consistency, messages decodable")
    p.add_argument("bag", help="bag directory")
    p.add_argument("--expect", nargs="+", default=[], metavar="TOPIC",
                   help="topics that must be present")
    p.add_argument("--contract", action="store_true",
                   help="expect every topic of the run contract (" + ", ".join(map(resolve, REQUIRED_TOPICS)) + ")")
    p.add_argument("--no-decode", action="store_true", help="skip deserialising every message")
    p = sub.add_parser("repair", help="rebuild metadata.yaml (and a finished MCAP) from the "
                                      "readable part of the MCAP, e.g. after a SIGKILL")
    p.add_argument("bag", help="bag directory")
    p.add_argument("--metadata-version", type=int, choices=(8, 9), default=None,
                   help="metadata version to write (default: what the bag was recorded with)")
    p.add_argument("--rewrite", choices=("auto", "always", "never"), default="auto",
                   help="rewrite the MCAP with summary and footer: auto = only when it lacks "
                        "them or has damage (default)")
    p.add_argument("--discard-original", action="store_true",
                   help="do not keep the damaged MCAP as <name>.mcap.orig")


def run(args) -> int:
    from . import tools
    try:
        if args.bag_command == "info":
            print(tools.bag_info(args.bag).format())
        elif args.bag_command == "validate":
            expect = list(args.expect) + ([resolve(t) for t in REQUIRED_TOPICS] if args.contract else [])
            print(tools.validate_bag(args.bag, expect_topics=expect,
                                     decode=not args.no_decode).format())
        elif args.bag_command == "repair":
            print(tools.repair_bag(args.bag, version=args.metadata_version, rewrite=args.rewrite,
                                   keep_original=not args.discard_original).format())
        return 0
    except BagError as exc:
        print(f"lpv-mpc bag {args.bag_command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:
        print(f"lpv-mpc bag {args.bag_command}: error: {exc.strerror or exc}: "
              f"{exc.filename or args.bag}", file=sys.stderr)
        return 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="lpv-mpc bag", description=__doc__.splitlines()[0])
    configure_parser(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
