"""A table-less calibration session read from files: a recording CSV of gyro and
accelerometer samples and its section list (docs/tableless.md).

The CSV has a header row naming ``gyr_x, gyr_y, gyr_z`` (or ``gyro_x``...) and
``acc_x, acc_y, acc_z`` (or ``accel_x``...) columns, in the units given (imucal's
example: deg/s and m/s^2); other columns are ignored; one row per sample at
``rate_hz``. The section list is a YAML (or JSON) mapping, imucal's
``{name: {start, end}}`` with its names (``x_p``, ``x_a``, ... the specific
force along +x, -x, ...; ``x_rot``, ... one turn about +x, clockwise seen from
+x: -360 deg) or any name with ``up: +x`` (static) or ``about: +x`` and
``angle`` (a rotation, default -360 deg); ``start`` and ``end`` are sample
indices, end excluded.

Without a noise model (``bench noise`` of a static recording of the unit),
each axis's is estimated from the static sections: the white part from the
variance of first differences (which a slow bias cancels), a Gauss-Markov
part from the variance left over, its correlation time from the sections'
autocorrelation (the longest section where it cannot be told). A drift slower
than the sections is not seen there; the static fit's chi-square test says
when the sections disagree beyond the model (analysis/tableless.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis.noise_terms import correlation_time_acf
from analysis.tableless import RotationSection, StaticSection
from analysis.uncertainty_budget import AxisNoise
from bench.schema import read_axis
from common import units as u
from common.errors import BenchError, ConfigError
from common.yamlfile import Node, load_file

IMUCAL_SECTIONS = {f"{a}_{s}": (sign * np.eye(3)[i]) for i, a in enumerate("xyz") for s, sign in (("p", 1.0), ("a", -1.0))}
IMUCAL_ROTATIONS = {f"{a}_rot": np.eye(3)[i] for i, a in enumerate("xyz")}
DEFAULT_ANGLE = -2 * math.pi  # imucal's: one turn clockwise seen from the axis (the gyro reads negative)
EDGE_S = 0.3  # s: the accelerometer's direction at a rotation's start and end, averaged over this
_GYRO = (("gyr_x", "gyr_y", "gyr_z"), ("gyro_x", "gyro_y", "gyro_z"))
_ACCEL = (("acc_x", "acc_y", "acc_z"), ("accel_x", "accel_y", "accel_z"))


@dataclass(frozen=True)
class Session:
    """The sections of a session in time order, SI; the samples' rate and count."""

    static: tuple[StaticSection, ...]
    rotations: tuple[RotationSection, ...]
    rate_hz: float
    samples: int
    gyro: np.ndarray  # (n, 3) rad/s: for the noise estimate
    accel: np.ndarray  # (n, 3) m/s^2
    static_rows: tuple[tuple[int, int], ...]  # [start, end) of each static section


def _columns(path: Path, header: list[str], options) -> list[int]:
    for names in options:
        if all(n in header for n in names):
            return [header.index(n) for n in names]
    raise BenchError(f"{path}:1: expected columns {', '.join(options[0])} (or {', '.join(options[1])}); "
                     f"the header has {', '.join(header) or 'none'}")


def read_samples(path: str | Path, gyro_unit: str, accel_unit: str) -> tuple[np.ndarray, np.ndarray]:
    """(gyro rad/s, accel m/s^2), (n, 3) each, of a session CSV (see the module doc)."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            header = [c.strip() for c in f.readline().strip().split(",")]
            g, a = _columns(path, header, _GYRO), _columns(path, header, _ACCEL)
            data = np.loadtxt(f, delimiter=",", usecols=g + a, ndmin=2)
    except OSError as exc:
        raise BenchError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise BenchError(f"{path}: not a session CSV of numbers ({exc})") from None
    if not len(data):
        raise BenchError(f"{path}: has no samples")
    if not np.all(np.isfinite(data)):
        row = int(np.flatnonzero(~np.isfinite(data).all(axis=1))[0])
        raise BenchError(f"{path}:{row + 2}: a value is not finite")
    gyro_factor = u.parse_quantity(f"1 {gyro_unit}", u.RATE).value
    accel_factor = u.parse_quantity(f"1 {accel_unit}", u.ACCELERATION).value
    return data[:, :3] * gyro_factor, data[:, 3:] * accel_factor


def _index(node: Node, n: int) -> int:
    return int(node.number(integer=True, minimum=0, maximum=n))


def read_session(csv_path, sections_path, rate_hz: float, gyro_unit: str = "deg/s",
                 accel_unit: str = "m/s^2") -> Session:
    """The session of a CSV and its section list (see the module doc); errors name the file and line."""
    if not (math.isfinite(rate_hz) and 0 < rate_hz <= 100_000):
        raise BenchError(f"--rate {rate_hz}: expected the samples' rate, Hz (0 to 100000)")
    gyro, accel = read_samples(csv_path, gyro_unit, accel_unit)
    n = len(gyro)
    root = load_file(sections_path)[0]
    if not root.is_mapping() or not root.keys():
        raise root.error("expected a mapping of section names to {start, end} (imucal's section list)")
    static, rotations, rows = [], [], []
    for name, node in sorted(root.items(), key=lambda kv: _index(kv[1].mapping(["start", "end", "up", "about", "angle"],
                                                                                required=["start", "end"])["start"], n)):
        start, end = _index(node["start"], n), _index(node["end"], n)
        if end - start < 2:
            raise node.error(f"section {name!r}: end {end} must be after start {start} (sample indices, end excluded)")
        if "up" in node or (name in IMUCAL_SECTIONS and "about" not in node):
            direction = read_axis(node["up"]) if "up" in node else IMUCAL_SECTIONS[name]
            static.append(StaticSection(name, np.asarray(direction, dtype=float), accel[start:end].mean(axis=0),
                                        gyro[start:end].mean(axis=0), start / rate_hz, end / rate_hz))
            rows.append((start, end))
        elif "about" in node or name in IMUCAL_ROTATIONS:
            axis = np.asarray(read_axis(node["about"]) if "about" in node else IMUCAL_ROTATIONS[name], dtype=float)
            angle = node["angle"].si(u.ANGLE) if "angle" in node else DEFAULT_ANGLE
            if not (math.isfinite(angle) and angle != 0):
                raise node["angle"].error("expected the rotation's total angle, such as -360 deg")
            edge = max(2, int(EDGE_S * rate_hz))
            first, last = accel[start:start + edge].mean(axis=0), accel[end - edge:end].mean(axis=0)
            rotations.append(RotationSection(name, axis, float(angle), gyro[start:end].sum(axis=0) / rate_hz,
                                             accel[start:end].sum(axis=0) / rate_hz, start / rate_hz, end / rate_hz,
                                             first / np.linalg.norm(first), last / np.linalg.norm(last)))
        else:
            raise node.error(f"section {name!r}: give 'up: +x' (a static section) or 'about: +x' (a rotation); "
                             f"imucal's names ({', '.join([*IMUCAL_SECTIONS, *IMUCAL_ROTATIONS])}) need neither")
    spans = sorted((s.start, s.end, s.label) for s in [*static, *rotations])
    for (a0, a1, a), (b0, b1, b) in zip(spans, spans[1:]):
        if b0 < a1 - 1e-12:
            raise ConfigError(str(sections_path), None, "", f"sections {a!r} and {b!r} overlap")
    return Session(tuple(static), tuple(rotations), rate_hz, n, gyro, accel, tuple(rows))


def estimated_noise(session: Session) -> tuple[tuple[AxisNoise, ...], tuple[AxisNoise, ...]]:
    """Each axis's noise from the static sections (see the module doc), (accel, gyro)."""
    out = []
    for samples in (session.accel, session.gyro):
        axes = []
        for i in range(3):
            parts = [samples[a:b, i] for a, b in session.static_rows]
            white = float(np.mean([np.var(np.diff(p)) / 2.0 for p in parts]))
            total = float(np.mean([np.var(p) for p in parts]))
            density = math.sqrt(white * 2.0 / session.rate_hz)  # per-sample variance N^2 fs / 2
            excess = total - white
            if excess > 0.1 * white:
                taus = [correlation_time_acf(p, session.rate_hz) for p in parts]
                taus = [t for t in taus if math.isfinite(t) and t > 0]
                longest = max(len(p) for p in parts) / session.rate_hz
                axes.append(AxisNoise(density, math.sqrt(excess), float(np.median(taus)) if taus else longest))
            else:
                axes.append(AxisNoise(density))
        out.append(tuple(axes))
    return out[0], out[1]


def analyze_session(csv_path, sections_path, rate_hz: float, dut: str, out_dir=None, gyro_unit: str = "deg/s",
                    accel_unit: str = "m/s^2", gravity: float | None = None, latitude_deg: float | None = None,
                    height_m: float = 0.0, noise_path: str | None = None, report=print, progress=None):
    """Calibrate a table-less session (analysis/tableless.py) and write ``OUT/SERIAL/calibration.json``
    and ``calibration.h`` (OUT defaults to the CSV's path without ``.csv``); returns the
    :class:`bench.analyze.DutCalibration`. ``gravity`` m/s^2, or from ``latitude_deg`` and ``height_m``
    (normal gravity); ``noise_path`` a noise.json of the unit (else estimated from the sections)."""
    from analysis.deterministic import NotEnoughData, compensated_residuals
    from analysis.earth import normal_gravity
    from analysis.error_model import compensate
    from analysis.scale_factor_linearity import not_estimated_linearity
    from analysis.tableless import calibrate_tableless
    from bench import __version__
    from bench.analyze import DutCalibration
    from bench.budget import document_noise
    from common.names import check_serial
    from bench.progress import Phases
    from bench.recording import check_site
    from reports.calibration_file import calibration_document, with_linearity, write_calibration

    progress = progress or Phases.silent()
    check_serial(dut, "DUT serial (--dut)")
    if gravity is None:
        if latitude_deg is None:
            raise BenchError("give the local gravity (--gravity 9.81) or the site (--latitude DEG [--height M])")
        check_site(str(csv_path), latitude_deg, height_m)
        gravity = normal_gravity(math.radians(latitude_deg), height_m)
    if not (math.isfinite(gravity) and 9.7 < gravity < 9.9):
        raise BenchError(f"--gravity {gravity}: expected the local gravity, 9.7 to 9.9 m/s^2")
    progress.phase(f"reading {Path(csv_path).name} and its sections")
    session = read_session(csv_path, sections_path, rate_hz, gyro_unit, accel_unit)
    if noise_path:
        model = document_noise(noise_path)
        accel_noise, gyro_noise = model.accel, model.gyro
    else:
        accel_noise, gyro_noise = estimated_noise(session)
        report(f"noise estimated from the {len(session.static)} static sections (give --noise noise.json from a static "
               "recording of the unit for a better one)")
    progress.phase(f"fitting {len(session.static)} static sections and {len(session.rotations)} rotations")
    try:
        result = calibrate_tableless(list(session.static), list(session.rotations), gravity, accel_noise, gyro_noise)
    except ValueError as exc:
        raise NotEnoughData(str(exc)) from None
    for label, why in result.rejected:
        report(f"warning: rotation {label!r} is not fitted: {why}")
    for note in result.notes:
        report(f"note: {note}")
    cal = result.calibration
    doc = calibration_document(cal, dut, f"session:{Path(csv_path).name}", __version__)
    why = "a table-less session tests one input magnitude per axis (+-1 g, one turn)"
    doc = with_linearity(doc, not_estimated_linearity("accel", why), not_estimated_linearity("gyro", why))
    doc["session"] = {"gravity_m_s2": gravity, "rejected": [{"section": s, "reason": r} for s, r in result.rejected],
                      "chi2": {k: {"chi2": c, "dof": d} for k, (c, d) in result.chi2.items()}, "notes": list(result.notes)}
    out = Path(out_dir) if out_dir is not None else Path(csv_path).with_suffix("")
    progress.phase(f"writing {dut}/calibration.json and calibration.h")
    json_path, header = write_calibration(out, doc)
    steps = [_step_means(s, gravity) for s in session.static]
    gyro = np.array([s.gyro for s in steps])
    accel = np.array([s.accel for s in steps])
    residuals = compensated_residuals(steps, *compensate(cal.model(), gyro, accel))
    return DutCalibration("imu", dut, cal, residuals, json_path, header, doc)


def _step_means(section: StaticSection, gravity: float):
    """A static section as the step means the residuals are taken over (the Earth rate left out: unknown here)."""
    from analysis.deterministic import STATIC, StepMeans

    return StepMeans(STATIC, section.gyro, section.accel, np.zeros(3), gravity * section.direction,
                     0.5 * (section.start + section.end), section.label)
