"""Alembic environment of the mission service (run by :func:`oacmab.service.db.migrate`)."""

from __future__ import annotations

from alembic import context

from oacmab.service.models import Base

config = context.config
connection = config.attributes.get("connection")
if connection is None:  # pragma: no cover - only the programmatic path is supported
    raise RuntimeError("run the migrations with oacmab.service.db.migrate(url)")
context.configure(connection=connection, target_metadata=Base.metadata)
with context.begin_transaction():
    context.run_migrations()
