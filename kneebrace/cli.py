"""Command line of the science package: ``python -m kneebrace <command>``.

Each command lives in its own module under :mod:`kneebrace.commands` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``. The installed ``kneebrace`` script
(:mod:`app.cli`) adds the product commands (``serve``, ``users``, ``apikeys``) on top.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Sequence

#: command name -> (module, one-line help). Modules are imported only when their command runs.
SCIENCE_COMMANDS: dict[str, tuple[str, str]] = {
    "validate": ("kneebrace.commands.validate", "laxity fit and brace calibration errors"),
    "gait": ("kneebrace.commands.gait", "write the default normative gait profile as CSV"),
    "bench": ("kneebrace.commands.bench", "speed of the plant solver against a naive baseline"),
    "simulate": ("kneebrace.commands.simulate", "run the braced knee with the thesis controller"),
    "experiments": ("kneebrace.commands.experiments", "reproduce thesis Chapter 5"),
}


def available(commands: dict[str, tuple[str, str]]) -> dict[str, tuple[str, str]]:
    """The commands whose modules are importable in this installation."""
    return {
        name: entry
        for name, entry in commands.items()
        if importlib.util.find_spec(entry[0]) is not None
    }


def build_parser(commands: dict[str, tuple[str, str]] | None = None) -> argparse.ArgumentParser:
    commands = available(SCIENCE_COMMANDS if commands is None else commands)
    parser = argparse.ArgumentParser(
        prog="kneebrace", description="Soft robotic knee brace: simulation and control."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in commands.items():
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        command_parser.set_defaults(_module=module_name)
        _add_arguments(module_name, command_parser)
    return parser


def _add_arguments(module_name: str, parser: argparse.ArgumentParser) -> None:
    module = importlib.import_module(module_name)
    module.add_arguments(parser)


def main(
    argv: Sequence[str] | None = None, commands: dict[str, tuple[str, str]] | None = None
) -> int:
    parser = build_parser(commands)
    args = parser.parse_args(argv)
    module = importlib.import_module(args._module)
    return int(module.run(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
