"""Ending a process at once."""

from __future__ import annotations

import logging
import os
import sys


def exit_now(code: int) -> None:
    """End this process with ``code`` without the interpreter's teardown
    (``os._exit``): the log handlers and the output streams flushed first (a
    closed pipe is no error: its reader went away), nothing else run. For a
    process whose files are all closed, or must not be touched again."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)
