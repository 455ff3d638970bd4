"""Alembic: ``upgrade head`` on an empty database builds exactly the models' schema (an
autogenerate comparison finds nothing to do), downgrade/upgrade round-trips, on SQLite and
PostgreSQL."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import Column, Integer, MetaData, inspect, text

from app.db.migrate import alembic_config, upgrade_to_head
from app.db.models import Base
from app.db.session import make_engine


def _engine(tmp_path: Path, database_url: str | None) -> Any:
    return make_engine(database_url or f"sqlite:///{tmp_path / 'migrate.sqlite3'}")


def _diff(engine: Any, metadata: MetaData) -> list[Any]:
    with engine.connect() as conn:
        context = MigrationContext.configure(
            conn, opts={"compare_type": True, "compare_server_default": True}
        )
        return list(compare_metadata(context, metadata))


def test_upgrade_head_on_an_empty_database_matches_the_models(
    tmp_path: Path, database_url: str | None
) -> None:
    engine = _engine(tmp_path, database_url)
    try:
        assert inspect(engine).get_table_names() == []
        upgrade_to_head(engine)
        tables = set(inspect(engine).get_table_names())
        assert tables == set(Base.metadata.tables) | {"alembic_version"}
        assert _diff(engine, Base.metadata) == []
        with engine.connect() as conn:
            head = conn.execute(text("SELECT version_num FROM alembic_version")).scalar_one()
        from alembic.script import ScriptDirectory

        script = ScriptDirectory.from_config(alembic_config(engine))
        assert head == script.get_current_head()
        upgrade_to_head(engine)  # every start runs it: a second run is a no-op
        assert _diff(engine, Base.metadata) == []
    finally:
        engine.dispose()


def test_the_comparison_would_see_a_model_change(tmp_path: Path) -> None:
    """The check above is not vacuous: a column added to the models without a migration shows."""
    engine = _engine(tmp_path, None)
    try:
        upgrade_to_head(engine)
        changed = MetaData()
        for table in Base.metadata.tables.values():
            table.to_metadata(changed)
        changed.tables["patients"].append_column(Column("new_field", Integer, nullable=True))
        diff = _diff(engine, changed)
        assert [d[0] for d in diff] == ["add_column"] and diff[0][3].name == "new_field"
    finally:
        engine.dispose()


def test_downgrade_to_base_and_upgrade_again(tmp_path: Path, database_url: str | None) -> None:
    from alembic import command

    engine = _engine(tmp_path, database_url)
    try:
        upgrade_to_head(engine)
        config = alembic_config(engine)
        with engine.begin() as conn:
            config.attributes["connection"] = conn
            command.downgrade(config, "base")
        assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
        upgrade_to_head(engine)
        assert _diff(engine, Base.metadata) == []
        # the append-only triggers come back with the schema
        with pytest.raises(Exception, match="append-only"), engine.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO audit_log (at, actor, action, target, outcome, detail) "
                    "VALUES (CURRENT_TIMESTAMP, 'a', 'b', '', 'ok', '')"
                )
            )
            conn.execute(text("DELETE FROM audit_log"))
    finally:
        engine.dispose()
