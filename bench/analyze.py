"""Analysing a stored run: the bridge between run files and the analyses.

For every completed position, wait and rate step with a record window, the
mean IMU outputs inside the window and the mean reference inputs computed
from the recorded table state, the step's mount and the run's site; then the
calibration of every IMU, written as ``calibration.json`` and stored in the
run file.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from analysis.deterministic import DYNAMIC, STATIC, Calibration, Residuals, StepMeans, calibrate, residuals
from analysis.earth import Site
from analysis.kinematics import AxisChain
from analysis.reference import body_inputs, step_reference
from bench import __version__
from bench.errors import RunFileError
from bench.runstore import open_run, write_analysis
from reports.calibration_file import calibration_document, write_json_atomic

STATIC_RATE = math.radians(1e-3)  # rad/s: a step whose table turns slower than this is static


def chain_and_site(f: h5py.File) -> tuple[AxisChain, Site]:
    t, s = f["table"].attrs, f["site"].attrs
    chain = AxisChain(tuple(str(n) for n in t["axis_names"]), np.array(t["axis_vectors"], dtype=float), float(s["heading_rad"]))
    return chain, Site(float(s["latitude_rad"]), float(s["height_m"]), float(s["heading_rad"]))


def run_step_means(path) -> dict[str, list[StepMeans]]:
    """{imu name: [StepMeans ...]} for every usable step of the run at ``path``."""
    out: dict[str, list[StepMeans]] = {}
    with open_run(path) as f:
        chain, site = chain_and_site(f)
        lever = {name: np.array(g.attrs["lever_arm_m"], dtype=float) for name, g in f["imus"].items()}
        out = {name: [] for name in f["imus"]}
        for key in sorted(f["steps"]):
            g = f["steps"][key]
            a = g.attrs
            if a["status"] != "complete" or a["kind"] not in ("position", "wait", "rate"):
                continue
            window = (float(a["record_start"]), float(a["record_end"]))
            if not (window[1] > window[0]):
                continue
            table = g["table"]
            tt, angle, rate = table["time"][()], table["angle"][()], table["rate"][()]
            inside = (tt >= window[0]) & (tt <= window[1])
            kind = DYNAMIC if a["kind"] == "rate" else STATIC
            if kind == STATIC and inside.any() and np.abs(rate[inside]).max() > STATIC_RATE:
                continue  # not at rest: a wait while something still turns
            label = f"{int(a['index'])}: {a['name']}"
            for name, ig in g["imu"].items():
                t = ig["time"][()]
                lo, hi = np.searchsorted(t, window[0], "left"), np.searchsorted(t, window[1], "right")
                if hi <= lo:
                    raise RunFileError(f"{path}: step {label} has no {name} sample in its record window")
                ref = step_reference(chain, site, np.array(ig.attrs["mount"]), lever[name], tt, angle, rate, window)
                out[name].append(StepMeans(kind, ig["gyro"][lo:hi].mean(axis=0), ig["accel"][lo:hi].mean(axis=0), ref.omega,
                                           ref.force, ref.time, label))
    return out


def run_truth(path) -> dict[str, dict[str, np.ndarray]]:
    """The true error parameters stored by a simulated run, {imu: {name: array}}."""
    with open_run(path) as f:
        return {name: {k: np.array(v) for k, v in g["truth"].attrs.items()} for name, g in f["imus"].items() if "truth" in g}


def dut_serials(path) -> dict[str, str]:
    with open_run(path) as f:
        return json.loads(f.attrs["dut_serials"])


@dataclass(frozen=True)
class DutCalibration:
    imu: str
    serial: str
    calibration: Calibration
    residuals: Residuals
    path: Path  # the calibration.json written


def analyze_run(path, out_dir=None, full_g: bool = False) -> list[DutCalibration]:
    """Calibrate every IMU of a stored run: write ``OUT/SERIAL/calibration.json``
    (OUT defaults to the run file's name without ``.h5``) and store the result
    under ``/analysis/calibration/IMU`` in the run file."""
    path = Path(path)
    with open_run(path) as f:
        run_id = str(f.attrs["run_id"])
    out_dir = Path(out_dir) if out_dir is not None else path.with_suffix("")
    serials = dut_serials(path)
    results = []
    for imu, steps in run_step_means(path).items():
        cal = calibrate(steps, full_g=full_g)
        res = residuals(cal, steps)
        doc = calibration_document(cal, serials[imu], run_id, __version__)
        json_path = write_json_atomic(out_dir / serials[imu] / "calibration.json", doc)
        write_analysis(path, "calibration", imu, _analysis_attrs(cal, res, doc), _step_table(steps))
        results.append(DutCalibration(imu, serials[imu], cal, res, json_path))
    return results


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
        "kind": np.array([s.kind for s in steps], dtype=h5py.string_dtype()),
        "label": np.array([s.label for s in steps], dtype=h5py.string_dtype()),
        "time": np.array([s.time for s in steps]),
        **{f: np.array([getattr(s, f) for s in steps]) for f in ("gyro", "accel", "omega_ref", "force_ref")},
    }


def run_recording(path, imu: str | None = None) -> tuple[str, tuple[np.ndarray, ...]]:
    """Every sample of one IMU of a run with its reference inputs at the sample
    times (table state interpolated): ``(imu, (time, gyro, accel, ref_rate,
    ref_force))``, SI, body frame — what a recording CSV holds."""
    columns: list[list[np.ndarray]] = [[], [], [], [], []]
    with open_run(path) as f:
        chain, site = chain_and_site(f)
        names = list(f["imus"])
        imu = imu or names[0]
        if imu not in names:
            raise RunFileError(f"{path}: no IMU named {imu!r} (IMUs: {', '.join(names)})")
        lever = np.array(f["imus"][imu].attrs["lever_arm_m"], dtype=float)
        for key in sorted(f["steps"]):
            g = f["steps"][key]
            if "imu" not in g or imu not in g["imu"] or g["table/time"].shape[0] == 0:
                continue
            ig, table = g["imu"][imu], g["table"]
            t = ig["time"][()]
            tt = table["time"][()]
            angle = np.unwrap(table["angle"][()], axis=0)
            rate = table["rate"][()]
            at = np.column_stack([np.interp(t, tt, angle[:, k]) for k in range(angle.shape[1])])
            rt = np.column_stack([np.interp(t, tt, rate[:, k]) for k in range(rate.shape[1])])
            ref_rate, ref_force = body_inputs(chain, site, np.array(ig.attrs["mount"]), lever, at, rt)
            for store, value in zip(columns, (t, ig["gyro"][()], ig["accel"][()], ref_rate, ref_force)):
                store.append(value)
    return imu, tuple(np.concatenate(c) for c in columns)
