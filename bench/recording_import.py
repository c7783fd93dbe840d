"""``bench import``: a recording CSV (docs/csv-import.md) as a run file.

The recording's samples are stored as one IMU's steps, cut where its
reference shows static positions and rate plateaus (the segmentation of
``bench analyze RECORDING.csv``, each step running from the end of the
previous segment to the end of its own, so the steps tile the recording), with
the reference inputs beside the samples. A recording without reference
columns is one static ``wait`` step, tagged ``noise``. From then on it is a
run like any other: ``bench analyze``, ``noise``, ``report``, ``verify``,
``export`` and ``replay`` take it. Its settings and declared analyses are
stored as the text ``import.yaml`` where a table run keeps its procedure, so
that a replay re-imports the stored samples with the same settings.
"""

from __future__ import annotations

import math
import unicodedata
from pathlib import Path

import numpy as np
import yaml

from analysis.deterministic import DYNAMIC
from analysis.segmentation import find_segments
from bench.recording import Recording, _axis_name, check_site, gravity_warning, read_recording, sample_rate
from bench.runstore import (ImportedRecording, ImportedStep, RunReader, file_sha256, new_run_id, read_sources,
                            write_imported_run)
from common import units as u
from common.errors import ConfigError, RunFileError
from common.names import check_serial

ANALYSES = ("calibration", "noise")
DESCRIPTION = "import.yaml"
_D = u.DEGREE


def _counter(time: np.ndarray, rate_hz: float) -> np.ndarray:
    """A sample counter from the times: consecutive for uniformly spaced
    samples, jumping over a gap (what a lost sample looks like in a run
    file), strictly increasing even where the times jitter."""
    index = np.arange(len(time))
    return np.maximum.accumulate(np.rint((time - time[0]) * rate_hz).astype(np.int64) - index) + index


def _steps(rec: Recording, name: str) -> tuple[ImportedStep, ...]:
    n = len(rec.time)
    if not np.all(np.isfinite(rec.ref_rate)):
        command = {"kind": "wait", "imported": True, "reference": None}
        return (ImportedStep("wait", "whole recording (no reference: taken as static)", ("noise",), f"{name}: rows 1-{n}",
                             0, n, (float(rec.time[0]), float(rec.time[-1])), command),)
    segments = find_segments(rec.time, rec.ref_rate, rec.ref_force)
    if not segments:
        raise ConfigError(rec.path, None, "ref_gyro_*", "the reference shows no static position or rate plateau of 2 s or more; "
                                                       "there is nothing to import as a step")
    bounds = [0] + [s.stop for s in segments[:-1]] + [n]
    steps = []
    for s, lo, hi in zip(segments, bounds[:-1], bounds[1:]):
        rows = slice(s.first, s.stop)
        mean_rate, mean_force = rec.ref_rate[rows].mean(axis=0), rec.ref_force[rows].mean(axis=0)
        if s.kind == DYNAMIC:
            kind, tags = "rate", ("multirate",)
            label = f"rate {np.linalg.norm(s.rate) / _D:.3f} deg/s about {_axis_name(s.rate)}"
        else:
            kind, tags, label = "position", ("multiposition",), "static position"
        command = {"kind": kind, "imported": True, "reference_rate_rad_s": mean_rate.tolist(),
                   "reference_force_m_s2": mean_force.tolist()}
        steps.append(ImportedStep(kind, label, tags, f"{name}: rows {lo + 1}-{hi}", lo, hi, (s.start, s.end), command))
    return tuple(steps)


def _description(settings: dict, analyses: tuple[str, ...]) -> str:
    head = "# bench import: how this run file was made from a recording (docs/csv-import.md); not a procedure to run\n"
    return head + yaml.safe_dump({"import": settings, "analyses": list(analyses)}, sort_keys=False)


def _recording(rec: Recording, run_id: str, mode: str, version: str, operator: str, settings: dict,
               analyses: tuple[str, ...], attrs: dict) -> ImportedRecording:
    has_reference = bool(np.all(np.isfinite(rec.ref_rate)))
    rate_hz = sample_rate(rec.time)
    latitude = settings["latitude_deg"]
    return ImportedRecording(
        run_id, mode, version, operator, settings["dut"], f"import of {settings['recording']}", DESCRIPTION,
        _description(settings, analyses), None if latitude is None else (math.radians(latitude), settings["height_m"]),
        rate_hz, rec.time, _counter(rec.time, rate_hz), rec.gyro, rec.accel, rec.ref_rate if has_reference else None,
        rec.ref_force if has_reference else None, _steps(rec, settings["recording"]), attrs)


def import_recording(path, out_dir="runs", dut: str = "recording", latitude_deg: float | None = None, height_m: float = 0.0,
                     operator: str = "", analyses: tuple[str, ...] | None = None, software_version: str = "",
                     report=print) -> tuple[Path, ImportedRecording]:
    """Write the recording CSV at ``path`` as ``OUT/RUN_ID.h5``; returns its
    path and what it holds. ``analyses`` are those the run declares (its
    acceptance expects them): by default ``calibration`` for a recording with
    a reference, ``noise`` for one without. Everything given is checked
    before the file is read; ``report`` receives a warning about the reference."""
    check_serial(dut, "DUT serial (--dut)")
    check_site(str(path), latitude_deg, height_m)
    if latitude_deg is None and height_m:
        raise ConfigError(str(path), None, "--height", "a height without --latitude: give both, or neither")
    if any(unicodedata.category(c) in ("Cc", "Cf") for c in Path(path).name):
        # the name is stored and printed as the run's procedure: it must not carry terminal controls
        raise ConfigError(repr(str(path)), None, "", "the file name holds control characters; rename the file")
    rec = read_recording(path, reference=False)
    has_reference = bool(np.all(np.isfinite(rec.ref_rate)))
    analyses = tuple(dict.fromkeys(analyses)) if analyses else (("calibration",) if has_reference else ("noise",))
    if "calibration" in analyses and not has_reference:
        raise ConfigError(str(path), None, "--analyses", "calibration needs the reference columns (ref_gyro_*, ref_accel_*), "
                                                         "which this recording does not have")
    settings = {"recording": Path(path).name, "sha256": file_sha256(path), "rows": len(rec.time),
                "reference": has_reference, "latitude_deg": latitude_deg, "height_m": float(height_m), "dut": dut}
    run_id = new_run_id()
    attrs = {"import_source_path": str(Path(path).resolve()), "import_source_sha256": settings["sha256"]}
    imported = _recording(rec, run_id, "import", software_version, operator, settings, tuple(analyses), attrs)
    out = Path(out_dir) / f"{run_id}.h5"
    write_imported_run(out, imported)
    static = [(0.5 * sum(s.record), np.array(s.command["reference_force_m_s2"])) for s in imported.steps if s.kind == "position"]
    warning = gravity_warning(path, static, latitude_deg, height_m)
    if warning:
        report(warning)
    return out, imported


def is_imported(path) -> bool:
    """True for a run file made by ``bench import`` (or a replay of one)."""
    with RunReader(path) as run:
        return "import_source_sha256" in run.attrs


def replay_import(path, out_dir, software_version: str) -> tuple[Path, ImportedRecording]:
    """``bench replay`` of an imported run: its stored samples and reference
    imported again, with its stored settings, by this software: a new run file
    (mode ``replay``, ``replay_source_*``) whose steps are the source's when
    the segmentation has not changed."""
    description = read_sources(path).procedure_files[0][1]
    try:
        doc = yaml.safe_load(description)
        settings, analyses = dict(doc["import"]), tuple(doc["analyses"])
    except (yaml.YAMLError, KeyError, TypeError, ValueError):
        raise RunFileError(f"{path}: the stored import settings ({DESCRIPTION}) cannot be read") from None
    columns: dict[str, list[np.ndarray]] = {k: [] for k in ("time", "gyro", "accel", "reference_rate", "reference_force")}
    with RunReader(path) as run:
        source_attrs = run.attrs
        for step in run.steps():
            for k, parts in columns.items():
                if not k.startswith("reference") or step.has_reference("imu"):
                    parts.append(step.imu_column("imu", k))
    data = {k: np.concatenate(v) if v else None for k, v in columns.items()}
    nan = np.full_like(data["gyro"], np.nan)
    rec = Recording(str(path), data["time"], data["gyro"], data["accel"],
                    nan if data["reference_rate"] is None else data["reference_rate"],
                    nan if data["reference_force"] is None else data["reference_force"])
    attrs = {"import_source_path": source_attrs["import_source_path"], "import_source_sha256": source_attrs["import_source_sha256"],
             "replay_source_run_id": source_attrs["run_id"], "replay_source_sha256": file_sha256(path),
             "replay_source_path": str(Path(path).resolve())}
    imported = _recording(rec, new_run_id(), "replay", software_version, str(source_attrs["operator"]), settings, analyses, attrs)
    out = Path(out_dir) / f"{imported.run_id}.h5"
    write_imported_run(out, imported)
    return out, imported
