"""Alembic's environment for the results database: migrations run on the
connection :mod:`bench.db.engine` hands over (``config.attributes["connection"]``),
inside its transaction and under its lock, never on a URL of their own."""

from alembic import context

from bench.db.schema import metadata

connection = context.config.attributes["connection"]
context.configure(connection=connection, target_metadata=metadata, render_as_batch=True)
with context.begin_transaction():
    context.run_migrations()
