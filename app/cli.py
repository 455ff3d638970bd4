"""The installed ``kneebrace`` command: the science commands plus the product's own."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from types import ModuleType

from kneebrace.cli import SCIENCE_COMMANDS, Command
from kneebrace.cli import main as science_main


def _serve() -> ModuleType:
    from app.commands import serve

    return serve


def _users() -> ModuleType:
    from app.commands import users

    return users


def _apikeys() -> ModuleType:
    from app.commands import apikeys

    return apikeys


def _audit() -> ModuleType:
    from app.commands import audit

    return audit


APP_COMMANDS: dict[str, Command] = {
    "serve": (_serve, "start the clinician dashboard and REST API"),
    "users": (_users, "manage clinician accounts"),
    "apikeys": (_apikeys, "manage API keys for clinic software"),
    "audit": (_audit, "verify the audit chain; list failed logins"),
}


def available_commands() -> dict[str, Command]:
    """Science commands plus the product commands."""
    return {**SCIENCE_COMMANDS, **APP_COMMANDS}


def main(argv: Sequence[str] | None = None) -> int:
    return science_main(argv, available_commands())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
