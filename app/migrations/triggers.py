"""The append-only triggers on the audit log and the profile versions, as revision 0001 made them.

Shared by the revisions that create them (0001) and lift them while rewriting rows (0002), so
that both use the same statements. A migration's effect must not change once released: a later
revision that needs other triggers adds its own functions here instead of editing these.
"""

from __future__ import annotations

from alembic import op

__all__ = ["APPEND_ONLY_TABLES", "append_only_triggers", "drop_append_only_triggers"]


APPEND_ONLY_TABLES = ("audit_log", "profile_versions")


def append_only_triggers() -> None:
    """Refuse UPDATE and DELETE on the audit log and on profile versions, in the database itself."""
    dialect = op.get_bind().dialect.name
    for table in APPEND_ONLY_TABLES:
        if dialect == "sqlite":
            for event in ("UPDATE", "DELETE"):
                op.execute(
                    f"CREATE TRIGGER {table}_no_{event.lower()} BEFORE {event} ON {table} "
                    f"BEGIN SELECT RAISE(ABORT, '{table} is append-only'); END"
                )
        elif dialect == "postgresql":
            op.execute(
                f"CREATE FUNCTION {table}_append_only() RETURNS trigger LANGUAGE plpgsql AS $$ "
                f"BEGIN RAISE EXCEPTION '{table} is append-only'; END $$"
            )
            op.execute(
                f"CREATE TRIGGER {table}_append_only BEFORE UPDATE OR DELETE ON {table} "
                f"FOR EACH ROW EXECUTE FUNCTION {table}_append_only()"
            )


def drop_append_only_triggers() -> None:
    dialect = op.get_bind().dialect.name
    for table in APPEND_ONLY_TABLES:
        if dialect == "sqlite":
            op.execute(f"DROP TRIGGER IF EXISTS {table}_no_update")
            op.execute(f"DROP TRIGGER IF EXISTS {table}_no_delete")
        elif dialect == "postgresql":
            op.execute(f"DROP TRIGGER IF EXISTS {table}_append_only ON {table}")
            op.execute(f"DROP FUNCTION IF EXISTS {table}_append_only()")
