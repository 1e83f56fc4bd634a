"""The ``facemocap`` console script: one entry point, subcommands registered by each part."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from facemocap import __version__

# Each module defines ``register(subparsers)`` and adds its own subcommands; a subcommand's
# parser sets ``func`` (args -> exit code). Listed explicitly so a broken module fails loudly.
COMMAND_MODULES = [
    "facemocap.server.commands",   # serve, demo, process, landmarks
    "facemocap.client.commands",   # info, health, subscribe, calibrate
    "facemocap.client.bridges",    # bridge unity, bridge vmc
    "facemocap.client.viewers",    # view, render, record, export
    "facemocap.client.bench",      # bench
    "facemocap.tools.commands",    # eval
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="facemocap", description=__doc__)
    parser.add_argument("--version", action="version", version=f"facemocap {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
