"""Analysing a stored run: the bridge between run files and the analyses.

For every completed position, wait and rate step with a record window, the
mean IMU outputs inside the window and the mean reference inputs computed
from the recorded table state, the step's mount and the run's site; then the
calibration of every IMU, written as ``calibration.json`` with its C header
``calibration.h`` and stored in the run's analysis store. Only a complete
run is analysed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis.deterministic import (DYNAMIC, STATIC, Calibration, Residuals, StepMeans, calibrate,
                                    residuals)
from analysis.earth import Site
from analysis.kinematics import AxisChain
from analysis.reference import StepReference, body_inputs, step_reference
from analysis.scale_factor_linearity import fit_linearity
from analysis.thermal_calibration import at_reference_steps, calibrate_over_temperature, thermal_residuals
from bench import __version__
from bench.progress import Phases
from bench.runstore import RunReader, dut_serials, is_being_written, read_run_info, require_intact, run_folder, write_analysis
from common.errors import RunFileError
from common.names import safe_filename
from reports.calibration_file import calibration_document, thermal_document, with_linearity, write_calibration

STATIC_RATE = math.radians(1e-3)  # rad/s: a step whose table turns slower than this is static


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def chain_and_site(run: RunReader) -> tuple[AxisChain, Site]:
    t, s = run.group_attrs("table"), run.group_attrs("site")
    chain = AxisChain(tuple(str(n) for n in t["axis_names"]), np.array(t["axis_vectors"], dtype=float), float(s["heading_rad"]))
    return chain, Site(float(s["latitude_rad"]), float(s["height_m"]), float(s["heading_rad"]))


def run_step_means(path, progress: Phases | None = None) -> dict[str, list[StepMeans]]:
    """{imu name: [StepMeans ...]} for every usable step of the run at ``path``;
    ``progress`` counts the steps read."""
    progress = progress or Phases.silent()
    with RunReader(path) as run:
        chain, site = chain_and_site(run)
        lever = {name: np.array(run.group_attrs(f"imus/{name}")["lever_arm_m"], dtype=float) for name in run.imu_names}
        out: dict[str, list[StepMeans]] = {name: [] for name in run.imu_names}
        starts = session_starts(run.attrs, path)
        steps = run.steps()
        progress.count(len(steps), "steps")
        progress.phase(f"reading {_count(len(steps), 'step')}: means and reference inputs")
        for step in steps:
            a = step.attrs
            progress.show(f"reading step {int(a['index'])}: {a['name']}")
            if a["status"] != "complete" or a["kind"] not in ("position", "wait", "rate"):
                progress.advance()
                continue
            window = (float(a["record_start"]), float(a["record_end"]))
            if not (window[1] > window[0]):
                progress.advance()
                continue
            table = step.table()
            tt, rate = table["time"], table["rate"]
            inside = (tt >= window[0]) & (tt <= window[1])
            kind = DYNAMIC if a["kind"] == "rate" else STATIC
            if kind == STATIC and inside.any() and np.abs(rate[inside]).max() > STATIC_RATE:
                progress.advance()
                continue  # not at rest: a wait while something still turns
            label = f"{int(a['index'])}: {a['name']}"
            for name in step.imus:
                lo, hi = step.record_rows(name)
                if hi <= lo:
                    raise RunFileError(f"{path}: step {label} has no {name} sample in its record window")
                ref = window_reference(path, step, name, lo, hi, chain, site, lever[name], window)
                temperature = np.asarray(step.imu_column(name, "temperature", lo, hi), dtype=float)
                out[name].append(StepMeans(kind, step.imu_column(name, "gyro", lo, hi).mean(axis=0),
                                           step.imu_column(name, "accel", lo, hi).mean(axis=0), ref.omega, ref.force,
                                           ref.time, label, 1 + sum(int(a["index"]) >= k for k in starts),
                                           window[1] - window[0],
                                           float(temperature.mean()) if np.isfinite(temperature).all() else float("nan")))
            progress.advance()
    return out


def session_starts(attrs, path) -> list[int]:
    """The first steps of a run's later sessions, where its IMUs' biases may
    have changed: those of a hardware run resumed with ``bench run --resume``
    (the unit may have been switched off and on in between), and a replay's
    of its source's. A simulated run is resumed by re-simulating what came
    before, so it is one session."""
    mode = str(attrs.get("mode", ""))
    key = {"hardware": "resumes", "replay": "replay_source_sessions"}.get(mode)
    if key is None or key not in attrs:
        return []
    try:
        value = json.loads(attrs[key])
        return sorted({int(r["from_step"]) if mode == "hardware" else int(r) for r in value})
    except (ValueError, TypeError, KeyError) as exc:
        raise RunFileError(f"{path}: attribute {key} is not a list of "
                           f"{'resumes with from_step' if mode == 'hardware' else 'step indices'} ({exc})") from None


def source_sessions(path) -> list[int]:
    """:func:`session_starts` of the run file at ``path``, for its replay."""
    with RunReader(path) as run:
        return session_starts(run.attrs, path)


def window_reference(path, step, imu: str, lo: int, hi: int, chain: AxisChain, site: Site, lever: np.ndarray,
                     window: tuple[float, float]) -> StepReference:
    """The mean reference inputs over a step's record window (rows lo:hi of
    ``imu``), body frame, SI: an imported recording's stored reference, or
    computed from the recorded table states; ``path`` names the run file in errors."""
    if step.has_reference(imu):
        return StepReference(step.imu_column(imu, "reference_rate", lo, hi).mean(axis=0),
                             step.imu_column(imu, "reference_force", lo, hi).mean(axis=0), 0.5 * (window[0] + window[1]))
    if step.table_length() == 0:
        raise RunFileError(f"{path}: step {step.attrs['index']} holds no reference inputs for {imu} (an imported recording "
                           "without reference columns): its outputs cannot be compared with what it sensed")
    t = step.table()
    return step_reference(chain, site, np.array(step.imu_attrs(imu)["mount"]), lever, t["time"], t["angle"], t["rate"], window)


def run_truth(path) -> dict[str, dict[str, np.ndarray]]:
    """The true error parameters stored by a simulated run, {imu: {name: array}}."""
    with RunReader(path) as run:
        return {name: t for name in run.imu_names if (t := run.truth(name)) is not None}


def run_identity(path) -> tuple[str, dict[str, str]]:
    """The run's id and its {imu: DUT serial} (every IMU has one)."""
    with RunReader(path) as run:
        serials = dut_serials(run.attrs["dut_serials"], path)
        unnamed = [name for name in run.imu_names if name not in serials]
        if unnamed:
            raise RunFileError(f"{path}: attribute dut_serials names no serial for {', '.join(unnamed)}")
        return str(run.attrs["run_id"]), serials


@dataclass(frozen=True)
class DutCalibration:
    imu: str
    serial: str
    calibration: Calibration
    residuals: Residuals
    path: Path  # the calibration.json written
    header: Path  # its calibration.h
    document: dict  # calibration.json's


def check_complete(path) -> None:
    """Refuse a run that did not complete: its steps are not the procedure's,
    and a calibration from them would be taken for the procedure's result."""
    info = read_run_info(path)
    if info.status == "running" and is_being_written(path):
        raise RunFileError(f"{path}: the run is still being written by another process; analyse it once it has ended")
    if info.status != "complete":
        raise RunFileError(f"{path}: the run is {info.shown_status}, not complete: it cannot be analysed "
                           f"(resume it with bench run --resume {path})")
    require_intact(path, "analysed")


def setpoints(path) -> tuple[list[float], int | None]:
    """The chamber setpoints (degC) of a run's temperature steps, in increasing order (none: a run without
    a chamber), and the order its procedure sets for a calibration over temperature (None: the data's)."""
    with RunReader(path) as run:
        order = run.attrs.get("calibration_temperature_order")
        return (sorted({json.loads(s.attrs["command"])["setpoint_degC"] for s in run.steps() if s.attrs["kind"] == "temperature"}),
                None if order is None else int(order))


def analyze_run(path, out_dir=None, full_g: bool = False, progress: Phases | None = None) -> list[DutCalibration]:
    """Calibrate every IMU of a complete run: write ``OUT/SERIAL/calibration.json``
    and ``calibration.h`` (OUT defaults to the run file's name without
    ``.h5``; SERIAL is the serial's safe file name) and store the result in the
    run's analysis store. Every IMU is calibrated before anything is written,
    so a refusal (:class:`NotEnoughData`) leaves no file behind. ``progress``
    follows the phases (checking, reading each step, fitting, writing)."""
    progress = progress or Phases.silent()
    path = Path(path)
    progress.phase("checking the run file")
    check_complete(path)
    run_id, serials = run_identity(path)
    out_dir = Path(out_dir) if out_dir is not None else run_folder(path)
    # steps at more than one chamber setpoint: one calibration of them would be true at no temperature
    chamber, order = setpoints(path)
    over_temperature = len(chamber) > 1
    done = []
    for imu, steps in run_step_means(path, progress).items():
        progress.phase(f"fitting the calibration of {imu} to {_count(len(steps), 'step')}"
                       + (" over temperature" if over_temperature else ""))
        done.append((imu, steps, *calibration_of(steps, serials[imu], run_id, full_g, over_temperature, order)))
    results = []
    for imu, steps, cal, res, doc in done:
        progress.phase(f"writing {safe_filename(serials[imu])}/calibration.json and calibration.h")
        # the user's files first: an --out that cannot be written stores nothing in the run's analyses
        json_path, header = write_calibration(out_dir, doc)
        write_analysis(path, "calibration", imu, _analysis_attrs(cal, res, doc), _step_table(steps))
        results.append(DutCalibration(imu, serials[imu], cal, res, json_path, header, doc))
    return results


def calibration_of(steps: list[StepMeans], dut: str, run_id: str, full_g: bool = False,
                   over_temperature: bool = False, order: int | None = None) -> tuple[Calibration, Residuals, dict]:
    """The calibration of one IMU's steps (over temperature: at its reference, its polynomials
    of ``order``, None: the data's), its residuals and its calibration.json document, the scale
    factors' asymmetry and nonlinearity included; :class:`NotEnoughData` where the steps cannot determine it."""
    if over_temperature:
        thermal = calibrate_over_temperature(steps, order=order, full_g=full_g)
        cal, res = thermal.at_reference(), thermal_residuals(thermal, steps)
        doc = thermal_document(thermal, dut, run_id, __version__, order is not None)
        linearity = fit_linearity(at_reference_steps(thermal, steps), full_g)
    else:
        cal = calibrate(steps, full_g=full_g)
        res, doc = residuals(cal, steps), calibration_document(cal, dut, run_id, __version__)
        linearity = fit_linearity(steps, full_g)
    return cal, res, with_linearity(doc, *linearity)


def _analysis_attrs(cal: Calibration, res: Residuals, doc: dict) -> dict:
    return {
        "calibration_json": json.dumps(doc), "software_version": __version__, "n_static": cal.n_static,
        "n_dynamic": cal.n_dynamic, "accel_error_correlation_time_s": cal.accelerometer.tau,
        "gyro_error_correlation_time_s": cal.gyroscope.tau, "accel_residual_before": res.accel_before,
        "accel_residual_after": res.accel_after, "gyro_residual_before": res.gyro_before, "gyro_residual_after": res.gyro_after,
        "accel_improvement_percent": res.accel_improvement, "gyro_improvement_percent": res.gyro_improvement,
    }


def _step_table(steps: list[StepMeans]) -> dict[str, np.ndarray]:
    return {
        "kind": np.array([s.kind for s in steps]),
        "label": np.array([s.label for s in steps]),
        "time": np.array([s.time for s in steps]),
        "temperature": np.array([s.temperature for s in steps]),
        **{f: np.array([getattr(s, f) for s in steps]) for f in ("gyro", "accel", "omega_ref", "force_ref")},
    }


def run_recording(path, imu: str | None = None, progress: Phases | None = None) -> tuple[str, tuple[np.ndarray, ...]]:
    """Every sample of one IMU of a run with its reference inputs at the sample
    times (table state interpolated): ``(imu, (time, gyro, accel, ref_rate,
    ref_force))``, SI, body frame — what a recording CSV holds. ``progress``
    counts the steps read."""
    progress = progress or Phases.silent()
    columns: list[list[np.ndarray]] = [[], [], [], [], []]
    with RunReader(path) as run:
        chain, site = chain_and_site(run)
        names = run.imu_names
        imu = imu or names[0]
        if imu not in names:
            raise RunFileError(f"{path}: no IMU named {imu!r} (IMUs: {', '.join(names)})")
        lever = np.array(run.group_attrs(f"imus/{imu}")["lever_arm_m"], dtype=float)
        tableless = run.group_attrs("table")["backend"] == "none"
        steps = run.steps()
        progress.count(len(steps), "steps")
        progress.phase(f"reading {imu} from {_count(len(steps), 'step')}, with its reference inputs")
        for step in steps:
            progress.show(f"reading step {int(step.attrs['index'])}: {step.attrs['name']}")
            if imu not in step.imus:
                progress.advance()
                continue
            t = step.imu_column(imu, "time")
            if step.has_reference(imu):
                ref_rate, ref_force = step.imu_column(imu, "reference_rate"), step.imu_column(imu, "reference_force")
            elif step.table_length() == 0:
                if not tableless:
                    progress.advance()
                    continue  # no table state to compute the reference from
                ref_rate = ref_force = np.full((len(t), 3), np.nan)  # an imported recording without a reference
            else:
                table = step.table()
                angle = np.unwrap(table["angle"], axis=0)
                at = np.column_stack([np.interp(t, table["time"], angle[:, k]) for k in range(angle.shape[1])])
                rt = np.column_stack([np.interp(t, table["time"], table["rate"][:, k]) for k in range(angle.shape[1])])
                ref_rate, ref_force = body_inputs(chain, site, np.array(step.imu_attrs(imu)["mount"]), lever, at, rt)
            for store, value in zip(columns, (t, step.imu_column(imu, "gyro"), step.imu_column(imu, "accel"), ref_rate, ref_force)):
                store.append(value)
            progress.advance()
    return imu, tuple(np.concatenate(c) for c in columns)
