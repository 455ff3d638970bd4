"""Shared bits of the product's CLI commands: settings and an opened, migrated database."""

from __future__ import annotations

from app.core.config import Settings
from app.db.migrate import upgrade_to_head
from app.db.session import Database


def open_database() -> Database:
    settings = Settings()
    if settings.database_url is None:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    db = Database.from_url(
        settings.resolved_database_url, busy_timeout_ms=settings.sqlite_busy_timeout_ms
    )
    upgrade_to_head(db.engine)
    return db
