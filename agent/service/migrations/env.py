"""Alembic's environment for the service's database: always run from code
(:meth:`agent.service.db.Database.migrate`), on the connection it hands over."""

from __future__ import annotations

from alembic import context

from agent.service.schema import Base

connection = context.config.attributes["connection"]
context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
with context.begin_transaction():
    context.run_migrations()
