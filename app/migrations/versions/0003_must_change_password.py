"""users.must_change_password: the one-time admin password must be changed at first sign-in

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-18 10:00:00

Existing users keep working (false); a new install's ``admin`` is created with true
(``app.services.accounts.bootstrap_admin``) and any password change clears it.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column(
        "users",
        sa.Column(
            "must_change_password", sa.Boolean(), nullable=False, server_default=sa.text("false")
        ),
    )


def downgrade() -> None:
    with op.batch_alter_table("users", schema=None) as batch_op:
        batch_op.drop_column("must_change_password")
