"""A stored run as the reports take it: what acceptance and the certificate
need of a run file and its analyses, loaded once by the run store
(:func:`bench.runstore.read_run_results`) and handed over. Reports render
it; they never open a file themselves (docs/architecture.md)."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

# the stored result document of each analysis, as its attribute is named
RESULT_DOCUMENTS = {"calibration": "calibration_json", "noise": "noise_json"}


@dataclass(frozen=True, eq=False)
class RunResults:
    """One run file and its stored analyses, plain values (SI as stored).

    ``analyses`` {analysis: {imu: stored attributes}} holds only analyses
    that left a result; ``tables`` {analysis: {imu: {name: array}}} their
    stored tables. ``temperatures`` the mean temperature each IMU reported
    over the run, degC (absent: none reported). ``folder`` is ``RUN/``
    beside ``RUN.h5``, where the DUTs' calibration files are."""

    path: str  # the run file, resolved
    sha256: str  # of the run file's bytes
    attrs: Mapping[str, Any]  # root attributes
    imus: Mapping[str, Mapping[str, Any]]  # /imus/NAME attributes
    site: Mapping[str, Any]
    table: Mapping[str, Any]
    procedure_text: str  # the procedure file as stored, the first of its sources
    station_text: str
    analyses: Mapping[str, Mapping[str, Mapping[str, Any]]]
    tables: Mapping[str, Mapping[str, Mapping[str, np.ndarray]]]
    temperatures: Mapping[str, float]
    folder: Path

    @property
    def status(self) -> str:
        return str(self.attrs["status"])

    @property
    def shown_status(self) -> str:
        """``running`` in a file nobody writes any more means the run was interrupted."""
        return "interrupted" if self.status == "running" else self.status


def analyses_digest(analyses: Mapping[str, Mapping[str, Mapping[str, Any]]], names) -> str:
    """SHA-256 over the stored result documents of the analyses ``names``
    (name, IMU, JSON text, sorted): what an acceptance record relies on
    besides the run file. A later analysis of another name does not change it."""
    h = hashlib.sha256()
    for name, key in RESULT_DOCUMENTS.items():
        if name not in names:
            continue
        for imu, attrs in sorted(analyses.get(name, {}).items()):
            h.update(f"{name}/{imu}\n".encode())
            h.update(str(attrs.get(key, "")).encode())
    return h.hexdigest()
