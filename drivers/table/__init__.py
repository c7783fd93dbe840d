"""Rate-table drivers: the :class:`~drivers.table.protocol.RateTable` protocol and its backends."""
