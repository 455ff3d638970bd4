"""One module per ``kneebrace`` command: ``add_arguments(parser)`` and ``run(args) -> int``."""

from __future__ import annotations

import argparse

from kneebrace.settings import number_specs

__all__ = ["add_pool_flags", "add_setting_flags"]


def add_setting_flags(group: argparse._ArgumentGroup, *, many: bool = False) -> None:
    """One flag per numeric :class:`kneebrace.settings.BraceSettings` field, from its
    :class:`~kneebrace.settings.NumberSpec` (flag, range, unit, description); ``many``: each
    flag takes one or more values (a study's arms)."""
    for name, spec in number_specs().items():
        unit = f" {spec.unit}" if spec.unit else ""
        group.add_argument(
            spec.cli_flag,
            dest=name,
            type=float,
            nargs="+" if many else None,
            default=None,
            help=f"{spec.doc} {spec.low:g}-{spec.high:g}{unit}",
        )


def add_pool_flags(parser: argparse.ArgumentParser) -> None:
    """``--workers`` and ``--progress`` of a command that runs many simulations in processes."""
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    parser.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar on stderr (default: only if stderr is a terminal)",
    )
