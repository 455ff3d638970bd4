"""Alembic environment; the app runs ``upgrade head`` itself on start (app.db.migrate)."""

from __future__ import annotations

from alembic import context
from sqlalchemy import Connection

from app.db.models import Base

config = context.config
target_metadata = Base.metadata


def run_migrations(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=connection.dialect.name == "sqlite",
    )
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is None:  # the alembic command line: build an engine from sqlalchemy.url
    from app.db.session import make_engine

    engine = make_engine(config.get_main_option("sqlalchemy.url") or "")
    with engine.connect() as conn:
        run_migrations(conn)
else:
    run_migrations(connection)
