"""Stochastic characterisation of a stored static run.

For every IMU: the longest completed static step (a `noise`-tagged one if
there is any), its six channels over the record window; the overlapping
Allan deviation with confidence intervals; the noise terms and Gauss-Markov
parameters fitted to it, the correlation time also from the autocorrelation;
then the paper's 6-state Kalman filter run over the record with the fitted
parameters, its convergence times and the residuals before and after removing
the tracked bias. Written as ``OUT/SERIAL/noise.json`` and stored as
analysis ``noise/IMU`` in the run's analysis store (:func:`bench.runstore.write_analysis`).

Measurements for the filter are the compensated outputs minus the reference
inputs when a calibration (``calibration.json``) is given; otherwise the
outputs minus their mean over the window, which at one static position
differs from that only by the scale factors (~1 %) acting on the noise.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from analysis.allan import AllanDeviation, overlapping_adev
from analysis.error_model import compensate
from analysis.gauss_markov import TrackResult, track
from analysis.noise_terms import NoiseTerms, correlation_time_acf, fit_noise_terms
from analysis.reference import step_reference
from bench import __version__
from bench.analyze import chain_and_site, check_complete, run_identity
from bench.errors import RunFileError
from bench.runstore import RunReader, run_folder, write_analysis
from bench.files import write_json_atomic
from bench.names import safe_filename
from reports.calibration_file import read_calibration

CHANNELS = ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z")
DECIMATE_HZ = 10.0  # rate at which the Kalman estimates are stored


@dataclass(frozen=True, eq=False)
class KalmanSummary:
    """What is kept of the filter run over a long record: per channel the
    convergence time, the steady posterior sigma and, decimated to
    ``DECIMATE_HZ``, the estimate and its sigma (arrays (k, 6))."""

    convergence_s: np.ndarray
    steady_sigma: np.ndarray
    time_s: np.ndarray
    estimate: np.ndarray
    sigma: np.ndarray


@dataclass(frozen=True, eq=False)
class NoiseAnalysis:
    imu: str
    serial: str
    step: str
    rate_hz: float
    duration_s: float
    allan: AllanDeviation
    terms: tuple[NoiseTerms, ...]
    acf_tau_s: np.ndarray
    kalman: KalmanSummary
    residual_before: np.ndarray
    residual_after: np.ndarray
    path: Path | None = None
    full_tracks: tuple[TrackResult, ...] = ()  # every sample's estimate, only when asked for


def _static_step(run: RunReader, imu: str):
    best = None
    for step in run.steps():
        a = step.attrs
        if a["status"] != "complete" or a["kind"] not in ("position", "wait") or imu not in step.imus:
            continue
        length = float(a["record_end"]) - float(a["record_start"])
        if not length > 0:
            continue
        score = ("noise" in json.loads(a["tags"]), length)
        if best is None or score > best[0]:
            best = (score, step)
    if best is None:
        raise RunFileError(f"the run has no completed static step with a record window for {imu}")
    return best[1]


def noise_of_imu(path, imu: str, calibration_path=None, keep_tracks: bool = False) -> NoiseAnalysis:
    """Noise analysis of one IMU, one channel at a time, so that a long record
    is never held in memory whole (a few copies of one channel at most)."""
    model = read_calibration(calibration_path) if calibration_path is not None else None
    with RunReader(path) as run:
        step = _static_step(run, imu)
        a = step.attrs
        window = (float(a["record_start"]), float(a["record_end"]))
        lo, hi = step.record_rows(imu)
        imu_attrs = step.imu_attrs(imu)
        rate_hz = float(imu_attrs["sample_rate_hz"])
        label = f"{int(a['index'])}: {a['name']}"
        if hi - lo < 100:
            raise RunFileError(f"{path}: step {label} holds only {hi - lo} samples of {imu}; too few for noise analysis")
        ref = None
        if model is not None:
            chain, site = chain_and_site(run)
            table = step.table()
            ref = step_reference(chain, site, np.array(imu_attrs["mount"]), np.array(run.group_attrs(f"imus/{imu}")["lever_arm_m"]),
                                 table["time"], table["angle"], table["rate"], window)
        allans, terms, acf, summaries, tracks, before, after = [], [], [], [], [], [], []
        for c, name in enumerate(CHANNELS):
            y = step.imu_column(imu, "gyro" if c < 3 else "accel", lo, hi, c % 3)
            allans.append(overlapping_adev(y, rate_hz))
            term = fit_noise_terms(allans[-1])
            terms.append(term)
            acf.append(correlation_time_acf(y, rate_hz))
            if term.gm_sigma <= 0 or term.gm_tau <= 0 or term.noise_density <= 0:
                raise RunFileError(f"{path}: no Gauss-Markov bias and white noise found in {name} of {imu}: nothing to track")
            z = _measurement(step, imu, lo, hi, c, model, ref) if model is not None else np.subtract(y, y.mean(), out=y)
            del y
            result = track(z, rate_hz, term.gm_sigma, term.gm_tau, term.noise_density)
            before.append(float(np.sqrt(np.mean(z * z))))
            z -= result.estimate
            after.append(float(np.sqrt(np.mean(z * z))))
            decimate = max(1, int(round(rate_hz / DECIMATE_HZ)))
            summaries.append((float(result.convergence_s[0]), float(np.sqrt(result.steady_variance[0])),
                              result.estimate[::decimate].copy(), np.sqrt(result.variance[::decimate])))
            if keep_tracks:
                tracks.append(result)
            del z, result
    first = allans[0]
    stack = lambda field: np.column_stack([getattr(x, field) for x in allans])  # noqa: E731
    allan = AllanDeviation(first.taus_s, stack("adev"), stack("low"), stack("high"), stack("edf"), stack("alpha"), first.n_terms)
    kalman = KalmanSummary(
        np.array([s[0] for s in summaries]), np.array([s[1] for s in summaries]),
        np.arange(len(summaries[0][2])) * decimate / rate_hz, np.column_stack([s[2] for s in summaries]),
        np.column_stack([s[3] for s in summaries]),
    )
    return NoiseAnalysis(imu, "", label, rate_hz, (hi - lo) / rate_hz, allan, tuple(terms), np.array(acf), kalman,
                         np.array(before), np.array(after), full_tracks=tuple(tracks))


def _measurement(step, imu: str, lo: int, hi: int, c: int, model, ref, block: int = 1 << 20) -> np.ndarray:
    """Channel c of (compensated outputs - reference), computed in blocks."""
    z = np.empty(hi - lo)
    for start in range(lo, hi, block):
        stop = min(start + block, hi)
        omega, force = compensate(model, step.imu_column(imu, "gyro", start, stop), step.imu_column(imu, "accel", start, stop))
        z[start - lo : stop - lo] = omega[:, c] - ref.omega[c] if c < 3 else force[:, c - 3] - ref.force[c - 3]
    return z


def analyze_noise(path, out_dir=None, calibrations: dict[str, str] | None = None) -> list[NoiseAnalysis]:
    """Noise analysis of every IMU of a static run; writes ``OUT/SERIAL/noise.json``
    and the analysis ``noise/IMU``."""
    path = Path(path)
    out_dir = Path(out_dir) if out_dir is not None else run_folder(path)
    run_id, serials = run_identity(path)
    check_complete(path)
    results = []
    for imu, serial in serials.items():
        r = noise_of_imu(path, imu, (calibrations or {}).get(imu))
        doc = noise_document(r, serial, run_id)
        json_path = write_json_atomic(out_dir / safe_filename(serial) / "noise.json", doc)
        write_analysis(path, "noise", imu, {"noise_json": json.dumps(doc), "software_version": __version__}, {
            "taus_s": r.allan.taus_s, "adev": r.allan.adev, "adev_low": r.allan.low, "adev_high": r.allan.high,
            "edf": r.allan.edf, "alpha": r.allan.alpha, "kalman_time_s": r.kalman.time_s,
            "kalman_estimate": r.kalman.estimate, "kalman_sigma": r.kalman.sigma,
        })
        results.append(NoiseAnalysis(**{**r.__dict__, "serial": serial, "path": json_path}))
    return results


def noise_document(r: NoiseAnalysis, serial: str, run_id: str) -> dict:
    """Everything of a noise analysis as JSON, SI (``terms``) and the field's units (``summary``)."""
    from reports.noise_summary import field_units

    return {
        "format": "bench-noise", "version": 1, "dut": serial, "run_id": run_id, "software_version": __version__,
        "step": r.step, "rate_hz": r.rate_hz, "duration_s": r.duration_s,
        "channels": {
            name: {
                "terms_si": asdict(r.terms[c]), "noise_density_si": r.terms[c].noise_density,
                "allan_floor_over_0664_si": r.terms[c].allan_floor_over_0664,
                "correlation_time_acf_s": None if math.isnan(r.acf_tau_s[c]) else float(r.acf_tau_s[c]),
                "kalman_convergence_s": float(r.kalman.convergence_s[c]),
                "kalman_steady_sigma_si": float(r.kalman.steady_sigma[c]),
                "residual_rms_before_si": float(r.residual_before[c]), "residual_rms_after_si": float(r.residual_after[c]),
                "summary": field_units(name, r.terms[c]),
            }
            for c, name in enumerate(CHANNELS)
        },
    }
