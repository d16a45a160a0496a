"""The ``flyby`` command line: the studio by default, and headless subcommands.

Each subcommand lives in its own module under ``app/`` and exposes ``register(subparsers)``;
its handler returns an exit status. Errors meant for the user (:class:`FlybyError`) become one
``error:`` line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from planner import FlybyError

# Modules that each add one subcommand; order is the order in ``flyby --help``.
COMMAND_MODULES = ("app.cli.studio", "app.cli.scene", "app.cli.field", "app.cli.plan", "app.cli.review",
                   "app.cli.render", "app.cli.upload")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flyby",
        description="Flyby Studio: plan one smooth, collision-free drone shot over several landmarks. "
        "Without a subcommand, starts the studio on the default scene.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["studio", *argv]  # `flyby --port 8081` is the studio with options
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except FlybyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `flyby scene info ... | head`: the reader has gone
        sys.stderr.close()
        return 0
