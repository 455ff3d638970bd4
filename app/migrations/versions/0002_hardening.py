"""audit hash chain, aggregated login failures, job leases

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-18 07:00:00

* ``audit_log.prev_hash`` / ``row_hash``: the tamper-evident chain (``app.services.audit``);
  existing rows are chained in id order here (the append-only triggers are lifted for that and
  put back in the same transaction).
* ``login_failures``: failed logins of unknown names and locked accounts, counted per name,
  address, reason and window (``app.services.accounts``).
* ``simulation_jobs.server_id`` / ``heartbeat_at``: which server runs a job and its lease
  (``app.services.jobs``); jobs of a server that stopped renewing it are failed.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from app.migrations.triggers import append_only_triggers, drop_append_only_triggers

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # The append-only triggers are lifted while the existing rows are chained (they are put
    # back in the same transaction; a table rebuilt by batch mode would lose them otherwise).
    drop_append_only_triggers()
    for name in ("prev_hash", "row_hash"):
        op.add_column(
            "audit_log",
            sa.Column(name, sa.String(length=64), nullable=False, server_default=sa.text("''")),
        )
    _chain_existing_rows()
    append_only_triggers()
    op.create_table(
        "login_failures",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("username", sa.String(length=64), nullable=False),
        sa.Column("address", sa.String(length=64), nullable=False),
        sa.Column("reason", sa.String(length=16), nullable=False),
        sa.Column("window_start", sa.DateTime(timezone=True), nullable=False),
        sa.Column("count", sa.Integer(), nullable=False),
        sa.Column("last_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("username", "address", "reason", "window_start"),
    )
    with op.batch_alter_table("login_failures", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_login_failures_window_start"), ["window_start"], unique=False
        )
    with op.batch_alter_table("simulation_jobs", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column(
                "server_id", sa.String(length=64), nullable=False, server_default=sa.text("''")
            )
        )
        batch_op.add_column(sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("simulation_jobs", schema=None) as batch_op:
        batch_op.drop_column("heartbeat_at")
        batch_op.drop_column("server_id")
    with op.batch_alter_table("login_failures", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_login_failures_window_start"))
    op.drop_table("login_failures")
    drop_append_only_triggers()
    with op.batch_alter_table("audit_log", schema=None) as batch_op:
        batch_op.drop_column("row_hash")
        batch_op.drop_column("prev_hash")
    append_only_triggers()


def _chain_existing_rows() -> None:
    """Hash the rows written before the chain existed, oldest first."""
    from app.services.audit import chain_hash

    bind = op.get_bind()
    audit = sa.table(
        "audit_log",
        sa.column("id", sa.Integer()),
        sa.column("at", sa.DateTime(timezone=True)),
        sa.column("clinic_id", sa.Integer()),
        *(sa.column(name, sa.Text()) for name in ("actor", "action", "target", "outcome")),
        sa.column("detail", sa.Text()),
        sa.column("prev_hash", sa.String()),
        sa.column("row_hash", sa.String()),
    )
    rows = bind.execute(sa.select(audit).order_by(audit.c.id)).all()
    prev = ""
    for row in rows:
        row_hash = chain_hash(
            prev, at=row.at, clinic_id=row.clinic_id, actor=row.actor, action=row.action,
            target=row.target, outcome=row.outcome, detail=row.detail,
        )  # fmt: skip
        bind.execute(
            audit.update().where(audit.c.id == row.id).values(prev_hash=prev, row_hash=row_hash)
        )
        prev = row_hash
