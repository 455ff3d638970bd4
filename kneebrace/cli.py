"""The ``kneebrace`` command line (installed script and ``python -m kneebrace``).

Each command lives in its own module with two functions, ``add_arguments(parser)`` and
``run(args) -> int``. The science commands are registered here (:data:`SCIENCE_COMMANDS`); other
parts of the distribution contribute commands through the entry-point group
:data:`COMMAND_GROUP` (``[project.entry-points."kneebrace.commands"]`` in ``pyproject.toml``),
each declaring the extra it needs: the product's ``serve``, ``users``, ``apikeys`` and ``audit``
point at :mod:`app.cli` and declare ``[app]``.

A contributed command whose extra is not installed (``pip install kneebrace`` without
``[app]``) is still listed, and calling it prints which extra to install and which of its
requirements are missing. That answer comes from the package metadata (the entry point's
declared extra and the distribution's ``Requires-Dist``), never from trying an import.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from types import ModuleType
from typing import Final

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

__all__ = [
    "COMMAND_GROUP",
    "Command",
    "SCIENCE_COMMANDS",
    "UnavailableCommand",
    "available_commands",
    "build_parser",
    "main",
    "missing_requirements",
]

#: Entry-point group through which a distribution contributes commands.
COMMAND_GROUP: Final = "kneebrace.commands"
#: The distribution whose extras the contributed commands declare.
DISTRIBUTION: Final = "kneebrace"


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


def _calibrate() -> ModuleType:
    from kneebrace.commands import calibrate

    return calibrate


#: A command: (loader of its module, one-line help). A module is imported only when its command
#: is parsed, so ``kneebrace --help`` stays quick.
Command = tuple[Callable[[], ModuleType], str]

SCIENCE_COMMANDS: dict[str, Command] = {
    "validate": (_validate, "laxity fit and brace calibration errors"),
    "gait": (_gait, "write the default normative gait profile as CSV"),
    "bench": (_bench, "speed of the plant solver against a naive baseline"),
    "simulate": (_simulate, "run one patient's braced knee through gait"),
    "experiments": (_experiments, "reproduce thesis Chapter 5"),
    "calibrate": (_calibrate, "re-run the brace calibration against App. J (minutes)"),
}


@dataclass(frozen=True)
class UnavailableCommand:
    """A contributed command whose declared extra is not (fully) installed.

    Attributes
    ----------
    name:
        The command, e.g. ``"serve"``.
    extras:
        The extras its entry point declares, e.g. ``("app",)``.
    missing:
        Requirements of those extras that are not installed (or not in the required version),
        as written in the distribution's metadata, e.g. ``("fastapi>=0.110",)``.
    """

    name: str
    extras: tuple[str, ...]
    missing: tuple[str, ...]

    @property
    def help(self) -> str:
        return f"(needs kneebrace[{','.join(self.extras)}], not installed)"

    def message(self) -> str:
        """What the user reads when calling the command."""
        extras = ",".join(self.extras)
        shown = ", ".join(self.missing[:6]) + (", ..." if len(self.missing) > 6 else "")
        return (
            f"kneebrace {self.name}: this command is part of the kneebrace[{extras}] extra, "
            f"which is not installed (missing: {shown}).\n"
            f"Install it with: pip install 'kneebrace[{extras}]' (from a checkout: "
            f"pip install -c constraints.txt -e '.[{extras}]')"
        )


def missing_requirements(extras: Sequence[str], *, distribution: str = DISTRIBUTION) -> list[str]:
    """Requirements of ``distribution``'s ``extras`` that are not installed in a matching
    version (from ``Requires-Dist``; nested extras such as ``uvicorn[standard]`` are checked by
    their base package)."""
    installed = {
        canonicalize_name(dist.metadata["Name"]): dist.version
        for dist in metadata.distributions()
        if dist.metadata["Name"]
    }
    missing = []
    for line in metadata.requires(distribution) or []:
        requirement = Requirement(line)
        marker = requirement.marker
        if marker is None or not any(marker.evaluate({"extra": extra}) for extra in extras):
            continue
        version = installed.get(canonicalize_name(requirement.name))
        if version is None or not requirement.specifier.contains(version, prereleases=True):
            missing.append(line.split(";")[0].strip())
    return missing


def available_commands() -> dict[str, Command | UnavailableCommand]:
    """The science commands, then every contributed command: its :data:`Command` if the extras
    it declares are installed, else an :class:`UnavailableCommand` saying what is missing."""
    commands: dict[str, Command | UnavailableCommand] = dict(SCIENCE_COMMANDS)
    for entry in sorted(metadata.entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        if entry.name in commands:
            raise RuntimeError(f"command {entry.name!r} is registered twice ({entry.value})")
        extras = tuple(entry.extras)
        missing = missing_requirements(extras) if extras else []
        if missing:
            commands[entry.name] = UnavailableCommand(entry.name, extras, tuple(missing))
        else:
            commands[entry.name] = entry.load()
    return commands


def build_parser(
    commands: Mapping[str, Command | UnavailableCommand] | None = None,
    argv: Sequence[str] | None = None,
) -> argparse.ArgumentParser:
    """The parser; with ``argv``, only the named command's options are loaded (the others'
    modules stay unimported)."""
    commands = available_commands() if commands is None else commands
    parser = argparse.ArgumentParser(
        prog="kneebrace", description="Soft robotic knee brace: simulation and control."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = None if argv is None else next((a for a in argv if a in commands), None)
    for name, command in commands.items():
        if isinstance(command, UnavailableCommand):
            sub.add_parser(name, help=command.help, description=command.help)
            continue
        load, help_text = command
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        command_parser.set_defaults(_load=load)
        if chosen is None or name == chosen:
            load().add_arguments(command_parser)
            _literal_percent_signs(command_parser)
    return parser


def _literal_percent_signs(parser: argparse.ArgumentParser) -> None:
    """Help texts are plain text written for people ("%BW", "+-10 %"); argparse would read a
    ``%`` as a format placeholder and fail on ``--help``, so every ``%`` is escaped here once."""
    for action in parser._actions:
        if action.help and "%(" not in action.help:
            action.help = action.help.replace("%", "%%")


def main(
    argv: Sequence[str] | None = None,
    commands: Mapping[str, Command | UnavailableCommand] | None = None,
) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    commands = available_commands() if commands is None else commands
    chosen = next((a for a in argv if not a.startswith("-")), None)
    unavailable = commands.get(chosen) if chosen is not None else None
    if isinstance(unavailable, UnavailableCommand):
        print(unavailable.message(), file=sys.stderr)
        return 2
    parser = build_parser(commands, argv)
    args = parser.parse_args(argv)
    return int(args._load().run(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
