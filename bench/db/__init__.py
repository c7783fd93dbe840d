"""The results database: an index of run files, analyses and acceptance
records for a production line's questions (docs/production-data.md).

``schema`` holds the tables, ``migrations`` their Alembic history,
``engine`` which database and a connection at this version's schema,
``index`` one run's rows, ``sync`` runs on disk into the database,
``live`` a run's rows while it runs, ``queries`` the tables the CLI prints.
Importing this package imports no database library (a run's process
follows it through ``live`` without one).
"""

HEARTBEAT_S = 10.0  # how often a live run's row is marked heard (runs.heard_utc)
SILENT_AFTER_S = 60.0  # a running row unheard for this long is shown as silent: its run killed, or its link down
