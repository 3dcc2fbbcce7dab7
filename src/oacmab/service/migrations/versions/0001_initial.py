"""The initial schema: missions, tokens, events, idempotency.

Revision ID: 0001
Revises:
Create Date: 2026-12-14
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "missions",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(64), nullable=False, unique=True),
        sa.Column("spec", sa.Text, nullable=False),
        sa.Column("created", sa.Float, nullable=False),
        sa.Column("n_events", sa.Integer, nullable=False),
        sa.Column("n_decisions", sa.Integer, nullable=False),
        sa.Column("chain", sa.String(64), nullable=False),
    )
    op.create_table(
        "tokens",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("mission_id", sa.Integer, sa.ForeignKey("missions.id"), nullable=False),
        sa.Column("token_hash", sa.String(64), nullable=False, unique=True),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("user", sa.String(64), nullable=False),
        sa.Column("created", sa.Float, nullable=False),
    )
    op.create_table(
        "events",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("mission_id", sa.Integer, sa.ForeignKey("missions.id"), nullable=False),
        sa.Column("seq", sa.Integer, nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("site", sa.Integer, nullable=False),
        sa.Column("label", sa.Integer, nullable=True),
        sa.Column("negative", sa.Boolean, nullable=False),
        sa.Column("user", sa.String(64), nullable=False),
        sa.Column("time", sa.Float, nullable=False),
        sa.Column("step", sa.Integer, nullable=True),
        sa.Column("scores", sa.Text, nullable=True),
        sa.Column("gamma1", sa.Float, nullable=True),
        sa.Column("digest", sa.String(64), nullable=False),
        sa.UniqueConstraint("mission_id", "seq", name="uq_events_mission_seq"),
    )
    op.create_table(
        "idempotency",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("mission_id", sa.Integer, sa.ForeignKey("missions.id"), nullable=False),
        sa.Column("key", sa.String(200), nullable=False),
        sa.Column("request_hash", sa.String(64), nullable=False),
        sa.Column("status", sa.Integer, nullable=False),
        sa.Column("response", sa.Text, nullable=False),
        sa.UniqueConstraint("mission_id", "key", name="uq_idempotency_mission_key"),
    )


def downgrade() -> None:
    for table in ("idempotency", "events", "tokens", "missions"):
        op.drop_table(table)
