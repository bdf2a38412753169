"""The ``fqlsni`` command line: one subcommand per module in ``offboard.commands``."""

from __future__ import annotations

import argparse
import importlib
import sys

# Order shown in --help. Each name is a module offboard.commands.<name>.
COMMANDS = ("fly", "missions", "sim", "check", "mocap", "keygen", "provision", "compare", "sweep", "tune", "wind",
            "bench")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fqlsni",
        description="FL + fuzzy-Q-learning SNI offboard controller for PX4 quadrotors.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"offboard.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"offboard.commands.{name}":
                continue  # subcommand not installed in this build
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
