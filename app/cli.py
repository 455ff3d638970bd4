"""The product's commands, contributed to the ``kneebrace`` command line.

``pyproject.toml`` registers each in the ``kneebrace.commands`` entry-point group with the extra
it needs (``serve = "app.cli:SERVE [app]"``); :func:`kneebrace.cli.available_commands` loads
them only when that extra is installed. The modules behind them import the product's
dependencies only when their command runs.
"""

from __future__ import annotations

from types import ModuleType

from kneebrace.cli import Command

__all__ = ["APIKEYS", "APP_COMMANDS", "AUDIT", "SERVE", "USERS"]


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


SERVE: Command = (_serve, "start the clinician dashboard and REST API")
USERS: Command = (_users, "manage clinician accounts")
APIKEYS: Command = (_apikeys, "manage API keys for clinic software")
AUDIT: Command = (_audit, "verify the audit chain; list failed logins")

#: The product's commands by name (the entry points in ``pyproject.toml`` name the same objects;
#: ``tests/test_packaging.py`` checks that the two agree).
APP_COMMANDS: dict[str, Command] = {
    "serve": SERVE,
    "users": USERS,
    "apikeys": APIKEYS,
    "audit": AUDIT,
}
