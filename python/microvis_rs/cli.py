"""The ``microvis`` command line. Each subcommand lives with its concern; this only dispatches."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from . import __version__
from ._native import BUILD_PROFILE


def _info(_args: argparse.Namespace) -> int:
    print(f"microvis_rs {__version__} (native build: {BUILD_PROFILE})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="microvis",
        description="Visual servoing of a cylindrical micro-part with three microscopes and a PI hexapod.",
    )
    parser.add_argument("--version", action="version", version=f"microvis_rs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    info = sub.add_parser("info", help="print the version and the native build profile")
    info.set_defaults(func=_info)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
