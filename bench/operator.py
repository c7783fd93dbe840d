"""Who answers a procedure's prompts."""

from __future__ import annotations

import logging
import sys
from typing import Protocol

from common.errors import BenchError

log = logging.getLogger("bench")


class OperatorCancelled(BenchError):
    """The operator declined a prompt: the run stops there."""


class Operator(Protocol):
    def confirm(self, message: str) -> None:
        """Return once the operator has done what ``message`` asks; raise
        :class:`OperatorCancelled` if they refuse."""


class AutoOperator:
    """Answers every prompt at once: the simulated bench, or ``--yes`` on hardware."""

    def confirm(self, message: str) -> None:
        log.info("prompt (answered automatically): %s", message)


class TerminalOperator:
    """Asks on the terminal: Enter goes on, 'q' cancels the run."""

    def __init__(self, stream=sys.stdin):
        self.stream = stream

    def confirm(self, message: str) -> None:
        sys.stderr.write(f"\n{message}\nPress Enter when done, or q then Enter to cancel the run: ")
        sys.stderr.flush()
        answer = self.stream.readline()
        if answer == "" or answer.strip().lower() in {"q", "quit", "n", "no"}:
            raise OperatorCancelled(f"the operator cancelled at the prompt: {message}")
