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


def _hexapod_sim(args: argparse.Namespace) -> int:
    from .simulation.hexapod_emulator import serve_forever

    return serve_forever(args.host, args.port, args.config, args.pose_port, args.print_config)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="microvis",
        description="Visual servoing of a cylindrical micro-part with three microscopes and a PI hexapod.",
    )
    parser.add_argument("--version", action="version", version=f"microvis_rs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    info = sub.add_parser(
        "info",
        help="print the version and the native build profile",
        description="Print the package version and the native module's build profile (release or debug).",
    )
    info.set_defaults(func=_info)
    sim = sub.add_parser("hexapod-sim", help="emulate a PI C-887 hexapod controller (GCS 2.0 over TCP)")
    sim.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    sim.add_argument("--port", type=int, default=50000, help="TCP port; 0 picks a free one (default: 50000)")
    sim.add_argument(
        "--config", metavar="FILE", help="TOML file: travel, velocity, noise, pivot, seed, faults, scene"
    )
    sim.add_argument(
        "--pose-port",
        type=int,
        metavar="PORT",
        help="also publish the platform's true pose and the [scene] on 127.0.0.1:PORT for sim cameras "
        "in other processes (camera address sim://N?pose=tcp://127.0.0.1:PORT); 0 picks a free one",
    )
    sim.add_argument(
        "--print-config",
        action="store_true",
        help="print the config (the defaults, or --config's) as a commented TOML file and exit",
    )
    sim.set_defaults(func=_hexapod_sim)
    from .experiments.commands import add_subcommands

    add_subcommands(sub)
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
