"""Errors the bench reports to its users.

Every error that stems from a file names the file, the line and the field,
and says what was expected, so that the user can fix it without reading code.
"""

from __future__ import annotations


class BenchError(Exception):
    """Base of every error the bench reports as a message rather than a traceback."""


class ConfigError(BenchError):
    """A procedure, station or other input file that cannot be used."""

    def __init__(self, file: str, line: int | None, field: str, message: str):
        self.file = file
        self.line = line
        self.field = field
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        return f"{where}: {self.field}: {self.message}" if self.field else f"{where}: {self.message}"


class PlanRefused(BenchError):
    """A compiled plan that violates the station's limits: nothing may move."""

    def __init__(self, violations: list[str]):
        self.violations = violations
        super().__init__("the procedure cannot run on this station:\n  " + "\n  ".join(violations))


class DeviceError(BenchError):
    """A device that failed, timed out, reported a fault or lost its connection."""


class StepTimeout(DeviceError):
    """A step whose settle condition was not reached in time."""


class RunFileError(BenchError):
    """A run file that cannot be read as a bench run."""


class RunWriteError(RunFileError):
    """The run file cannot take more data: a full disk, a file-size limit, an
    I/O error. The message starts ``disk full:`` when it ran out of room."""
