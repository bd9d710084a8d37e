"""Initial schema: sites, epochs, subjects, measurements, assessments.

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
        "sites",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("key", sa.String(200), nullable=False, unique=True),
        sa.Column("name", sa.String(400), nullable=False),
        sa.Column("created_at", sa.DateTime, nullable=False),
    )
    op.create_table(
        "epochs",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column(
            "site_id", sa.Integer, sa.ForeignKey("sites.id", ondelete="CASCADE"), nullable=False
        ),
        sa.Column("name", sa.String(10), nullable=False),
        sa.Column("time", sa.DateTime, nullable=False),
        sa.Column("status", sa.String(20), nullable=False),
        sa.UniqueConstraint("site_id", "name", name="uq_epoch_site_name"),
    )
    op.create_table(
        "subjects",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column(
            "site_id", sa.Integer, sa.ForeignKey("sites.id", ondelete="CASCADE"), nullable=False
        ),
        sa.Column("kind", sa.String(20), nullable=False),
        sa.Column("key", sa.String(200), nullable=False),
        sa.Column("name", sa.String(400), nullable=False),
        sa.Column("crack", sa.String(200), nullable=True),
        sa.Column("detail", sa.Text, nullable=True),
        sa.UniqueConstraint("site_id", "kind", "key", name="uq_subject_site_kind_key"),
    )
    op.create_table(
        "measurements",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column(
            "subject_id",
            sa.Integer,
            sa.ForeignKey("subjects.id", ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column(
            "epoch_id", sa.Integer, sa.ForeignKey("epochs.id", ondelete="SET NULL"), nullable=True
        ),
        sa.Column("time", sa.DateTime, nullable=False),
        sa.Column("quantity", sa.String(100), nullable=False),
        sa.Column("value", sa.Float, nullable=False),
        sa.Column("sigma", sa.Float, nullable=True),
        sa.Column("unit", sa.String(20), nullable=False),
        sa.Column("source", sa.String(200), nullable=False),
        sa.UniqueConstraint(
            "subject_id", "quantity", "time", "source", name="uq_measurement_identity"
        ),
    )
    op.create_index("ix_measurement_series", "measurements", ["subject_id", "quantity", "time"])
    op.create_table(
        "assessments",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column(
            "subject_id",
            sa.Integer,
            sa.ForeignKey("subjects.id", ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column("quantity", sa.String(100), nullable=False),
        sa.Column("time", sa.DateTime, nullable=False),
        sa.Column("value", sa.Float, nullable=False),
        sa.Column("expected", sa.Float, nullable=True),
        sa.Column("residual", sa.Float, nullable=True),
        sa.Column("sigma", sa.Float, nullable=True),
        sa.Column("limit", sa.Float, nullable=True),
        sa.Column("status", sa.String(10), nullable=False),
        sa.Column("method", sa.String(20), nullable=False),
        sa.Column("message", sa.Text, nullable=False),
        sa.UniqueConstraint("subject_id", "quantity", "time", name="uq_assessment_identity"),
    )


def downgrade() -> None:
    op.drop_table("assessments")
    op.drop_index("ix_measurement_series", table_name="measurements")
    op.drop_table("measurements")
    op.drop_table("subjects")
    op.drop_table("epochs")
    op.drop_table("sites")
