"""Recording CSVs (the design's import contract): reading, checking, writing.

Columns, one header row, comma-separated, in any order::

    time_s, gyro_x_dps, gyro_y_dps, gyro_z_dps, accel_x_g, accel_y_g, accel_z_g,
    ref_gyro_x_dps, ref_gyro_y_dps, ref_gyro_z_dps, ref_accel_x_g, ref_accel_y_g, ref_accel_z_g

IMU outputs and the table's reference, both in the IMU body frame; the
reference is the true angular rate (Earth rate included) and specific force;
1 g = 9.80665 m/s^2. Documented in ``docs/csv-import.md``.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis.deterministic import DYNAMIC, StepMeans
from analysis.earth import HEIGHT_RANGE, normal_gravity
from analysis.segmentation import Segment, find_segments
from common import units as u
from common.errors import ConfigError
from common.names import check_serial, safe_filename

_D, _G0 = u.DEGREE, u.STANDARD_GRAVITY
COLUMNS = (
    "time_s", "gyro_x_dps", "gyro_y_dps", "gyro_z_dps", "accel_x_g", "accel_y_g", "accel_z_g",
    "ref_gyro_x_dps", "ref_gyro_y_dps", "ref_gyro_z_dps", "ref_accel_x_g", "ref_accel_y_g", "ref_accel_z_g",
)
MAX_SAMPLE_INTERVAL = 0.5  # s: an IMU recording sampled slower than 2 Hz is taken for a time column in another unit
LATITUDE_LIMIT = 90.0  # deg


@dataclass(frozen=True, eq=False)
class Recording:
    """A recording in SI: time s, gyro and ref_rate rad/s, accel and ref_force m/s^2."""

    path: str
    time: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    ref_rate: np.ndarray
    ref_force: np.ndarray


def _data_lines(path: Path):
    """(1-based file line, text) of every data row, as :func:`numpy.loadtxt`
    sees them: after the header, blank and ``#`` comment lines skipped."""
    with open(path, encoding="utf-8-sig") as f:
        next(f, None)
        for number, line in enumerate(f, start=2):
            text = line.split("#", 1)[0].rstrip("\r\n")
            if text:
                yield number, text


def _line_of_row(path: Path, row: int) -> int:
    """The file line of data row ``row`` (0-based)."""
    for k, (number, _) in enumerate(_data_lines(path)):
        if k == row:
            return number
    return row + 2


def _bad_cell(path: Path, names: list[str], wanted: tuple[str, ...]) -> ConfigError:
    """The first cell that is not a number, or row with too few cells, named by file line and column."""
    name = str(path)
    for number, text in _data_lines(path):
        cells = text.split(",")
        if len(cells) < len(names):
            return ConfigError(name, number, "", f"{len(cells)} cell(s), expected {len(names)} as in the header")
        for column in wanted:
            cell = cells[names.index(column)].strip()
            try:
                float(cell)
            except ValueError:
                return ConfigError(name, number, column, f"{cell[:40]!r} is not a number")
    return ConfigError(name, None, "", "not a table of numbers")


def read_recording(path: str | Path, reference: bool = True) -> Recording:
    """Read and check a recording CSV; errors name the file, its 1-based line
    (the header is line 1) and the column. A UTF-8 byte-order mark is accepted.
    With ``reference=False`` the ``ref_*`` columns may be left out (they are
    then NaN): a noise recording needs none."""
    path = Path(path)
    name = str(path)
    if path.exists() and not path.is_file():
        # a pipe or a device would be read twice (header, then data) and hashed empty
        raise ConfigError(name, None, "", "not a regular file (a folder, a pipe or a device); give a CSV file")
    try:
        with open(path, encoding="utf-8-sig") as f:
            header = f.readline()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(name, None, "", f"cannot be read: {exc}") from None
    names = [h.strip() for h in header.strip().split(",")]
    wanted = COLUMNS if reference or any(c in names for c in COLUMNS[7:]) else COLUMNS[:7]
    missing = [c for c in wanted if c not in names]
    if missing:
        raise ConfigError(name, 1, "header", f"missing column(s) {', '.join(missing)}; expected {', '.join(wanted)}")
    dupes = {c for c in names if names.count(c) > 1}
    if dupes:
        raise ConfigError(name, 1, "header", f"column(s) given twice: {', '.join(sorted(dupes))}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": said below, with the line
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, usecols=[names.index(c) for c in wanted],
                              encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(name, None, "", f"cannot be read: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except ValueError:
        raise _bad_cell(path, names, wanted) from None
    if len(data) < 2:
        raise ConfigError(name, 2, "", "the recording holds fewer than two rows")
    bad = ~np.isfinite(data)
    if bad.any():
        row, col = map(int, np.argwhere(bad)[0])
        raise ConfigError(name, _line_of_row(path, row), wanted[col],
                          f"not a finite number (NaN or infinite) in {int(bad.any(axis=1).sum())} row(s)")
    steps = np.diff(data[:, 0])
    if np.any(steps <= 0):
        row = int(np.nonzero(steps <= 0)[0][0]) + 1
        what = "repeats" if steps[row - 1] == 0 else "goes backwards from"
        raise ConfigError(name, _line_of_row(path, row), "time_s", f"time {what} the previous row ({float(data[row - 1, 0])!r} -> "
                                                                   f"{float(data[row, 0])!r}); it must increase strictly")
    interval, span = float(np.median(steps)), float(data[-1, 0] - data[0, 0])
    if interval > MAX_SAMPLE_INTERVAL:
        raise ConfigError(name, None, "time_s", f"the median sample interval is {interval:g} s ({1 / interval:.3g} Hz) over "
                                                f"{span:g} s: time_s looks like milliseconds (or another unit); "
                                                f"it must be in seconds, sampled at {1 / MAX_SAMPLE_INTERVAL:g} Hz or faster")
    if len(wanted) < len(COLUMNS):
        data = np.column_stack([data, np.full((len(data), 6), np.nan)])
    return Recording(name, data[:, 0], data[:, 1:4] * _D, data[:, 4:7] * _G0, data[:, 7:10] * _D, data[:, 10:13] * _G0)


def sample_rate(time: np.ndarray) -> float:
    """Samples per second of a recording's times: from the median interval,
    refined over the whole span by the number of intervals it holds (robust
    to gaps, and to times written with few digits, such as Unix epochs)."""
    dt = np.diff(time)
    intervals = np.rint(dt / float(np.median(dt)))  # each one alone: 1, or more across a gap
    return float(intervals.sum()) / float(time[-1] - time[0])


def check_site(where: str, latitude_deg: float | None, height_m: float) -> None:
    """Refuse a site that is not on Earth: latitude finite within +-90 deg,
    height finite within :data:`HEIGHT_RANGE`."""
    if latitude_deg is not None and not (math.isfinite(latitude_deg) and abs(latitude_deg) <= LATITUDE_LIMIT):
        raise ConfigError(where, None, "--latitude", f"{latitude_deg!r} deg is not a latitude; expected a number from "
                                                     f"-{LATITUDE_LIMIT:g} to {LATITUDE_LIMIT:g} deg")
    if not (math.isfinite(height_m) and HEIGHT_RANGE[0] <= height_m <= HEIGHT_RANGE[1]):
        raise ConfigError(where, None, "--height", f"{height_m!r} m is not a site height; expected a number from "
                                                   f"{HEIGHT_RANGE[0]:g} to {HEIGHT_RANGE[1]:g} m")


def gravity_warning(path, static: list[tuple[float, np.ndarray]], latitude_deg: float | None, height_m: float) -> str | None:
    """A warning when a static position's mean reference specific force
    (``static``: (time s, force m/s^2) pairs) is off local gravity by more
    than 0.1 %; None without a latitude or when every position agrees."""
    if latitude_deg is None:
        return None
    g = normal_gravity(math.radians(latitude_deg), height_m)
    for t, force in static:
        f = float(np.linalg.norm(force))
        if abs(f - g) > 1e-3 * g:
            hint = ("in standard g rather than local gravity" if abs(f - g) < 0.01 * g else
                    "in g, as the ref_accel_*_g columns must be (not m/s^2 or another unit)")
            return (f"warning: {path}: at {t:.1f} s the reference specific force is {f:.5f} m/s^2, "
                    f"local gravity is {g:.5f} m/s^2: is the reference {hint}?")
    return None


def step_means(rec: Recording, segments: list[Segment]) -> list[StepMeans]:
    out = []
    for i, s in enumerate(segments):
        sl = slice(s.first, s.stop)
        out.append(StepMeans(s.kind, rec.gyro[sl].mean(axis=0), rec.accel[sl].mean(axis=0), rec.ref_rate[sl].mean(axis=0),
                             rec.ref_force[sl].mean(axis=0), 0.5 * (s.start + s.end), f"segment {i}"))
    return out


def describe_segments(segments: list[Segment]) -> str:
    lines = [f"{sum(s.kind != DYNAMIC for s in segments)} static positions and "
             f"{sum(s.kind == DYNAMIC for s in segments)} rate plateaus found:"]
    for i, s in enumerate(segments):
        what = "static" if s.kind != DYNAMIC else f"rate {np.linalg.norm(s.rate) / _D:8.3f} deg/s about {_axis_name(s.rate)}"
        lines.append(f"  {i:>3}  {s.start:10.2f} - {s.end:10.2f} s  ({s.duration:6.2f} s)  {what}")
    return "\n".join(lines)


def _axis_name(rate: np.ndarray) -> str:
    i = int(np.argmax(np.abs(rate)))
    return ("+" if rate[i] > 0 else "-") + "xyz"[i]


def analyze_recording(path, out_dir=None, latitude_deg=None, height_m=0.0, full_g=False, dut="recording", report=print,
                      progress=None):
    """``bench analyze RECORDING.csv``: segment, calibrate, write
    ``OUT/DUT/calibration.json`` and ``calibration.h``. The DUT serial and
    the site are checked before the file is read. ``report`` receives the
    segments found and warnings; raises :class:`NotEnoughData` when the
    recording cannot be calibrated. ``progress`` (a
    :class:`bench.progress.Phases`) follows the phases."""
    from bench.analyze import DutCalibration, calibration_of
    from bench.progress import Phases
    from reports.calibration_file import write_calibration

    progress = progress or Phases.silent()
    check_serial(dut, "DUT serial (--dut)")
    check_site(str(path), latitude_deg, height_m)
    progress.phase(f"reading {Path(path).name}")
    rec = read_recording(path)
    progress.phase(f"finding the static positions and rate plateaus of {len(rec.time)} samples")
    segments = find_segments(rec.time, rec.ref_rate, rec.ref_force)
    report(describe_segments(segments))
    progress.phase(f"means of the {len(segments)} segments")
    steps = step_means(rec, segments)
    warning = gravity_warning(path, [(s.time, s.force_ref) for s in steps if s.kind != DYNAMIC], latitude_deg, height_m)
    if warning:
        report(warning)
    progress.phase(f"fitting the calibration to {len(steps)} segments")
    cal, res, doc = calibration_of(steps, dut, f"recording:{Path(path).name}", full_g)
    out = Path(out_dir) if out_dir is not None else Path(path).with_suffix("")
    progress.phase(f"writing {safe_filename(dut)}/calibration.json and calibration.h")
    json_path, header = write_calibration(out, doc)
    return DutCalibration("imu", dut, cal, res, json_path, header, doc)


WRITE_BLOCK = 50_000  # rows written at a time (and counted as done)


def write_recording(path, time, gyro, accel, ref_rate, ref_force, progress=None) -> None:
    """Write a recording CSV from SI arrays (the inverse of :func:`read_recording`)
    to ``path`` (a file name, or a text file open for writing); a reference
    that is NaN throughout (none was recorded) is left out. Written in blocks
    of rows, which ``progress`` (a :class:`bench.progress.Phases`) counts."""
    from bench.progress import Phases

    progress = progress or Phases.silent()
    with_reference = not np.all(np.isnan(ref_rate))
    names = COLUMNS if with_reference else COLUMNS[:7]
    n = len(time)
    progress.count(n, "samples")
    progress.phase(f"writing {n} samples")
    with contextlib.ExitStack() as stack:
        f = path if hasattr(path, "write") else stack.enter_context(open(path, "w", encoding="utf-8"))
        for start in range(0, max(n, 1), WRITE_BLOCK):
            rows = slice(start, start + WRITE_BLOCK)
            parts = [time[rows], gyro[rows] / _D, accel[rows] / _G0]
            if with_reference:
                parts += [ref_rate[rows] / _D, ref_force[rows] / _G0]
            data = np.column_stack(parts)
            np.savetxt(f, data, delimiter=",", header=",".join(names) if start == 0 else "", comments="", fmt="%.12g")
            progress.advance(len(data))
