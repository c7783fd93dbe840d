"""Shared fixtures: the built-in station, small procedures written on the fly."""

from __future__ import annotations

import os

# one BLAS thread per test process: xdist already runs a process per core (and one), and threaded BLAS on the
# small fits here only oversubscribes the machine (measured 8x slower on a loaded 2-core machine)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import textwrap  # noqa: E402
from pathlib import Path

import pytest

from bench.station import load_station

ROOT = Path(__file__).resolve().parent.parent
PROCEDURES = ROOT / "procedures"
BUILTIN_STATION = (ROOT / "bench" / "stations" / "simulated.yaml").read_text()


@pytest.fixture(scope="session")
def station():
    return load_station()


@pytest.fixture
def write(tmp_path):
    """write(name, yaml_text) -> path of a dedented file in a temporary folder."""

    def _write(name: str, text: str) -> Path:
        path = tmp_path / name
        path.write_text(textwrap.dedent(text).lstrip())
        return path

    return _write


@pytest.fixture
def station_text():
    """The built-in station's YAML, to derive variants from."""
    return BUILTIN_STATION


ONE_AXIS = "    - {name: rotary, axis: +z, range: continuous, rate_limit: 500 deg/s, acceleration_limit: 200 deg/s^2}\n"


def with_axes(station_text: str, axes: str) -> str:
    """The built-in station's text with its table axes replaced by ``axes`` (YAML list items)."""
    start = station_text.index("  axes:\n") + len("  axes:\n")
    return station_text[:start] + axes + station_text[station_text.index("  simulation:\n"):]


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker per core and one more, which runs while the others'
    tests wait on real time (Modbus timeouts, watchdogs, killed processes):
    170 s instead of 215 s for the default set on 2 cores (measured 2026-12-21)."""
    return (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1) + 1
