"""Who answers a procedure's prompts."""

from __future__ import annotations

import logging
import sys
from typing import Protocol

from common.errors import BenchError
from common.names import check_serial

log = logging.getLogger("bench")


class OperatorCancelled(BenchError):
    """The operator declined a prompt: the run stops there."""


class Operator(Protocol):
    def confirm(self, message: str) -> str | None:
        """Return once the operator has done what ``message`` asks, saying who
        answered and where (stored with the prompt step; None: not known);
        raise :class:`OperatorCancelled` if they refuse."""


class AutoOperator:
    """Answers every prompt at once: the simulated bench, or ``--yes`` on hardware."""

    def confirm(self, message: str) -> str:
        log.info("prompt (answered automatically): %s", message)
        return "answered automatically (a simulated station, or --yes)"


class TerminalOperator:
    """Asks on the terminal: Enter goes on, 'q' cancels the run."""

    def __init__(self, stream=sys.stdin):
        self.stream = stream

    def confirm(self, message: str) -> str:
        sys.stderr.write(f"\n{message}\nPress Enter when done, or q then Enter to cancel the run: ")
        sys.stderr.flush()
        answer = self.stream.readline()
        if answer == "" or answer.strip().lower() in {"q", "quit", "n", "no"}:
            raise OperatorCancelled(f"the operator cancelled at the prompt: {message}")
        return "at the terminal"


def resolve_serials(config, duts: list[str] | None, ask=None) -> list[str]:
    """DUT serials, one per IMU: from ``--dut``, else asked for with ``ask(imu,
    default)`` (a terminal on hardware), else the station's. Duplicates are refused."""
    if duts:
        if len(duts) != len(config.imus):
            raise BenchError(f"--dut was given {len(duts)} time(s); station {config.name} has {len(config.imus)} IMU(s)")
        serials = list(duts)
    elif ask is not None:
        serials = [ask(imu.name, imu.serial) for imu in config.imus]
    else:
        serials = [imu.serial for imu in config.imus]
    seen = {}
    for imu, serial in zip(config.imus, serials):
        check_serial(serial, f"the DUT serial of {imu.name}")
        if serial in seen:
            raise BenchError(f"serial {serial!r} is given to both {seen[serial]} and {imu.name}; every DUT of a batch needs its own")
        seen[serial] = imu.name
    return serials


def ask_serial(imu: str, default: str) -> str:
    """The operator's answer at a terminal (a barcode scanner is a keyboard); Enter takes ``default``."""
    sys.stderr.write(f"DUT serial for {imu} [{default}] (q to cancel): ")
    sys.stderr.flush()
    answer = sys.stdin.readline()
    if answer == "" or answer.strip().lower() == "q":
        raise OperatorCancelled(f"the operator cancelled at the serial prompt for {imu}")
    return answer.strip() or default
