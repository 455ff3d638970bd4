"""Command line of the science package: ``python -m kneebrace <command>``.

Each command lives in its own module under :mod:`kneebrace.commands` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``. The installed ``kneebrace`` script
(:mod:`app.cli`) adds the product commands (``serve``, ``users``, ``apikeys``) on top.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from types import ModuleType


def _validate() -> ModuleType:
    from kneebrace.commands import validate

    return validate


def _gait() -> ModuleType:
    from kneebrace.commands import gait

    return gait


def _bench() -> ModuleType:
    from kneebrace.commands import bench

    return bench


def _simulate() -> ModuleType:
    from kneebrace.commands import simulate

    return simulate


def _experiments() -> ModuleType:
    from kneebrace.commands import experiments

    return experiments


#: A command: (loader of its module, one-line help). A module is imported only when its command
#: is parsed, so ``kneebrace --help`` stays quick.
Command = tuple[Callable[[], ModuleType], str]

SCIENCE_COMMANDS: dict[str, Command] = {
    "validate": (_validate, "laxity fit and brace calibration errors"),
    "gait": (_gait, "write the default normative gait profile as CSV"),
    "bench": (_bench, "speed of the plant solver against a naive baseline"),
    "simulate": (_simulate, "run one patient's braced knee through gait"),
    "experiments": (_experiments, "reproduce thesis Chapter 5"),
}


def build_parser(
    commands: dict[str, Command] | None = None, argv: Sequence[str] | None = None
) -> argparse.ArgumentParser:
    """The parser; with ``argv``, only the named command's options are loaded (the others'
    modules stay unimported)."""
    commands = SCIENCE_COMMANDS if commands is None else commands
    parser = argparse.ArgumentParser(
        prog="kneebrace", description="Soft robotic knee brace: simulation and control."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = None if argv is None else next((a for a in argv if a in commands), None)
    for name, (load, help_text) in commands.items():
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        command_parser.set_defaults(_load=load)
        if chosen is None or name == chosen:
            load().add_arguments(command_parser)
    return parser


def main(argv: Sequence[str] | None = None, commands: dict[str, Command] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(commands, argv)
    args = parser.parse_args(argv)
    return int(args._load().run(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
