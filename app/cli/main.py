"""The ``flyby`` command line: the studio by default, and headless subcommands.

Each subcommand lives in its own module under ``app/cli/`` and exposes ``register(parser)``,
which adds its arguments and handler to the parser :data:`COMMANDS` made for it; the handler
returns an exit status. Only the module of the command being run is imported, and it imports
the planner's stages in the functions that run them (they take a second or more to load), so
``flyby --help``, a command's help and a mistyped command answer at once. Errors meant for the user (:class:`FlybyError`) become one ``error:`` line on stderr
and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Iterable

from planner import FlybyError

# name -> (module, one-line help), in the order of ``flyby --help``
COMMANDS: dict[str, tuple[str, str]] = {
    "studio": ("app.cli.studio", "open the studio in your browser (the default command)"),
    "scene": ("app.cli.scene", "inspect or convert a scene file"),
    "field": ("app.cli.field", "compute a landmark's view quality field"),
    "plan": ("app.cli.plan", "plan a flight and write plan.json, overview.png, storyboard.png and mission files"),
    "review": ("app.cli.review", "measure the shots of a plan (crop, coverage, centred, in shot, occlusion)"),
    "render": ("app.cli.render", "render the planned flight through the drone camera as an .mp4 video"),
    "upload": ("app.cli.upload", "upload a .plan mission to a vehicle over MAVLink and read it back"),
}


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The ``flyby`` parser, with the arguments of ``commands`` (None: of every command)."""
    parser = argparse.ArgumentParser(
        prog="flyby",
        description="Flyby Studio: plan one smooth, collision-free drone shot over several landmarks. "
        "Without a subcommand, starts the studio on the default scene.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = set(COMMANDS if commands is None else commands)
    for name, (module, help_text) in COMMANDS.items():
        command = sub.add_parser(name, help=help_text)
        if name in wanted:
            importlib.import_module(module).register(command)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["studio", *argv]  # `flyby --port 8081` is the studio with options
    args = build_parser(argv[:1]).parse_args(argv)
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
