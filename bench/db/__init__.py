"""The results database: an index of run files, analyses and acceptance
records for a production line's questions (docs/production-data.md).

``schema`` holds the tables, ``migrations`` their Alembic history,
``engine`` which database and a connection at this version's schema,
``index`` one run's rows, ``sync`` runs on disk into the database,
``queries`` the tables the CLI prints.
"""
