"""The installed ``kneebrace`` command: the science commands plus the product's own."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from kneebrace.cli import SCIENCE_COMMANDS
from kneebrace.cli import main as science_main

APP_COMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("app.commands.serve", "start the clinician dashboard and REST API"),
    "users": ("app.commands.users", "manage clinician accounts"),
    "apikeys": ("app.commands.apikeys", "manage API keys for clinic software"),
    "audit": ("app.commands.audit", "verify the audit chain; list failed logins"),
}


def available_commands() -> dict[str, tuple[str, str]]:
    """Science commands plus the product commands."""
    return {**SCIENCE_COMMANDS, **APP_COMMANDS}


def main(argv: Sequence[str] | None = None) -> int:
    return science_main(argv, available_commands())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
