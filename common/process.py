"""Ending a process: at once, and with its parent."""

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


def die_with_parent(parent: int) -> None:
    """Have the kernel kill this process when process ``parent`` ends (Linux's
    prctl PR_SET_PDEATHSIG; nothing elsewhere), as one process would have died:
    a helper forked by a command killed with kill -9 must not live on."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # it ended before that was set
        os._exit(0)

