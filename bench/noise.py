"""Stochastic characterisation of a stored static run.

For every IMU: the longest completed static step (a `noise`-tagged one if
there is any), its six channels over the record window; the overlapping
Allan deviation with confidence intervals; the noise model fitted to the
Allan variances at octave taus, each term only where the data show it
(:mod:`analysis.noise_terms`), the correlation time also from the
autocorrelation; then, for every channel with a Gauss-Markov bias, the
paper's Kalman filter run over the record with the fitted parameters, its
convergence time and the residuals before and after removing the tracked
bias (a channel without one has nothing to track and says so). Written as ``OUT/SERIAL/noise.json`` and stored as
analysis ``noise/IMU`` in the run's analysis store (:func:`bench.runstore.write_analysis`).

Measurements for the filter are the compensated outputs minus the reference
inputs when a calibration (``calibration.json``) is given; otherwise the
outputs minus their mean over the window, which at one static position
differs from that only by the scale factors (~1 %) acting on the noise.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis.allan import AllanDeviation, averaging_factors, overlapping_adev, select, with_edf
from analysis.error_model import compensate
from analysis.gauss_markov import TrackResult, track
from analysis.noise_terms import NoiseTerms, correlation_time_acf, fit_noise_terms, octave_taus
from bench import __version__
from bench.analyze import chain_and_site, check_complete, run_identity, window_reference
from bench.progress import Phases
from bench.runstore import RunReader, run_folder, write_analysis
from common.errors import RunFileError
from common.files import write_json_atomic
from common.names import safe_filename
from reports.calibration_file import read_calibration

CHANNELS = ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z")
DECIMATE_HZ = 10.0  # rate at which the Kalman estimates are stored
MIN_SAMPLES = 100  # fewest samples a record needs for noise analysis
UNIFORM = 0.01  # largest relative departure of a sample interval from the nominal or median one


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
    fit_taus_s: np.ndarray  # the octave taus the noise model was fitted at, s
    fit_adev: np.ndarray  # (k, 6) the Allan deviation there
    path: Path | None = None
    full_tracks: tuple[TrackResult, ...] = ()  # every sample's estimate, only when asked for


def _static_step(run: RunReader, imu: str):
    """The step whose noise to analyse, with ``imu``'s rows ``(lo, hi)`` in its record window."""
    best = None
    for step in run.steps():
        a = step.attrs
        if a["status"] != "complete" or a["kind"] not in ("position", "wait") or imu not in step.imus:
            continue
        if not float(a["record_end"]) > float(a["record_start"]):
            continue
        lo, hi = step.record_rows(imu)
        score = ("noise" in json.loads(a["tags"]), hi - lo)  # the first of equally long ones, as for a recording CSV
        if best is None or score > best[0]:
            best = (score, step, lo, hi)
    if best is None:
        raise RunFileError(f"the run has no completed static step with a record window for {imu}")
    return best[1:]


def _irregular(dt: np.ndarray, interval: float) -> np.ndarray:
    """Indices of the sample intervals ``dt`` (s) that depart from ``interval``
    by more than ``UNIFORM``: a lost sample, or irregular times."""
    return np.flatnonzero(np.abs(dt / interval - 1) > UNIFORM)


def noise_of_imu(path, imu: str, calibration_path=None, keep_tracks: bool = False, progress: Phases | None = None) -> NoiseAnalysis:
    """Noise analysis of one IMU of a run file, one channel at a time, so that
    a long record is never held in memory whole (a few copies of one channel at most).
    ``progress`` is told each phase and each channel done."""
    progress = progress or Phases.silent()
    model = read_calibration(calibration_path) if calibration_path is not None else None
    with RunReader(path) as run:
        progress.show(f"{imu}: finding its static step")
        step, lo, hi = _static_step(run, imu)
        a = step.attrs
        window = (float(a["record_start"]), float(a["record_end"]))
        imu_attrs = step.imu_attrs(imu)
        rate_hz = float(imu_attrs["sample_rate_hz"])
        label = f"{int(a['index'])}: {a['name']}"
        if hi - lo < MIN_SAMPLES:
            raise RunFileError(f"{path}: step {label} holds only {hi - lo} samples of {imu}; too few for noise analysis")
        progress.phase(f"{imu}: checking {hi - lo} sample times of step {label}")
        t = step.imu_column(imu, "time", lo, hi)
        off = _irregular(np.diff(t), 1.0 / rate_hz)
        if len(off):
            k = int(off[0])
            raise RunFileError(f"{path}: step {label}: {imu}'s samples are not uniformly spaced ({len(off)} interval(s) "
                               f"off 1/{rate_hz:.6g} Hz by more than {UNIFORM:.0%}, the first after {float(t[k]):.6g} s, "
                               f"{float(t[k + 1] - t[k]):.6g} s long): the Allan deviation needs uniformly spaced samples")
        del t
        ref = None
        if model is not None:
            chain, site = chain_and_site(run)
            ref = window_reference(path, step, imu, lo, hi, chain, site, np.array(run.group_attrs(f"imus/{imu}")["lever_arm_m"]),
                                   window)

        def channel(c: int) -> np.ndarray:
            return step.imu_column(imu, "gyro" if c < 3 else "accel", lo, hi, c % 3)

        def measurement(c: int, y: np.ndarray) -> np.ndarray:
            return _measurement(step, imu, lo, hi, c, model, ref) if model is not None else np.subtract(y, y.mean(), out=y)

        return analyse_channels(imu, label, rate_hz, hi - lo, channel, measurement, keep_tracks, progress)


def analyse_channels(imu: str, label: str, rate_hz: float, n: int, channel, measurement, keep_tracks: bool = False,
                     progress: Phases | None = None) -> NoiseAnalysis:
    """The analysis of six channels of ``n`` uniformly spaced samples at
    ``rate_hz``: ``channel(c)`` gives channel c (SI, a fresh array),
    ``measurement(c, y)`` what the filter tracks (y minus its mean, or the
    compensated output minus the reference). ``progress`` is told each
    channel's phases (reading, Allan deviation, fitting, Kalman filter) and
    each channel done."""
    progress = progress or Phases.silent()
    allans, fits, terms, acf, summaries, tracks, before, after = [], [], [], [], [], [], [], []
    decimate = max(1, int(round(rate_hz / DECIMATE_HZ)))
    kept = len(range(0, n, decimate))
    # one pass over the record for the shown taus and the fit's octaves together
    m_shown = averaging_factors(n, rate_hz)
    m_fit = np.round(octave_taus(n, rate_hz) * rate_hz)
    for c in range(len(CHANNELS)):
        what = f"{imu} {CHANNELS[c].replace('_', ' ')}"
        progress.show(f"{what}: reading")
        y = channel(c)
        if not np.isfinite(y).all():
            bad = np.flatnonzero(~np.isfinite(y))
            raise RunFileError(f"{CHANNELS[c]} of {imu} over {label} holds {len(bad)} value(s) that are not finite "
                               f"(NaN or infinite), the first at sample {bad[0]}: the noise analysis needs finite samples")
        if not np.ptp(y) > 0:
            raise RunFileError(f"{CHANNELS[c]} of {imu} is constant over {label} (a stuck or saturated output): "
                               "it has no noise to analyse")
        progress.phase(f"{what}: Allan deviation")
        both = overlapping_adev(y, rate_hz, taus_s=np.union1d(m_shown, m_fit) / rate_hz)
        m_both = np.round(both.taus_s * rate_hz)
        fits.append(select(both, np.isin(m_both, m_fit)))
        progress.phase(f"{what}: fitting the noise terms")
        term = fit_noise_terms(fits[-1], rate_hz)
        shown = select(both, np.isin(m_both, m_shown))
        # the bounds from the fitted model's degrees of freedom: exact for a mixture of noises
        allans.append(with_edf(shown, term.edf(shown.taus_s, shown.n_terms, rate_hz)))
        terms.append(term)
        acf.append(correlation_time_acf(y, rate_hz))
        tracked = term.has_gauss_markov and term.noise_density is not None
        if tracked:
            progress.phase(f"{what}: Kalman filter")
        z = measurement(c, y)
        del y
        before.append(float(np.sqrt(np.mean(z * z))))
        if not tracked:  # nothing to track: analysed all the same
            after.append(before[-1])
            summaries.append((math.nan, math.nan, np.full(kept, np.nan), np.full(kept, np.nan)))
            progress.advance()
            continue
        result = track(z, rate_hz, term["gm_sigma"].value, term["gm_tau"].value, term.noise_density)
        z -= result.estimate
        after.append(float(np.sqrt(np.mean(z * z))))
        summaries.append((float(result.convergence_s[0]), float(np.sqrt(result.steady_variance[0])),
                          result.estimate[::decimate].copy(), np.sqrt(result.variance[::decimate])))
        if keep_tracks:
            tracks.append(result)
        del z, result
        progress.advance()
    first = allans[0]
    stack = lambda field: np.column_stack([getattr(x, field) for x in allans])  # noqa: E731
    allan = AllanDeviation(first.taus_s, stack("adev"), stack("low"), stack("high"), stack("edf"), stack("alpha"), first.n_terms)
    octave = np.column_stack([f.adev for f in fits])
    kalman = KalmanSummary(
        np.array([s[0] for s in summaries]), np.array([s[1] for s in summaries]),
        np.arange(kept) * decimate / rate_hz, np.column_stack([s[2] for s in summaries]),
        np.column_stack([s[3] for s in summaries]),
    )
    return NoiseAnalysis(imu, "", label, rate_hz, n / rate_hz, allan, tuple(terms), np.array(acf), kalman,
                         np.array(before), np.array(after), fits[0].taus_s, octave, full_tracks=tuple(tracks))


def noise_of_recording(path, progress: Phases | None = None) -> NoiseAnalysis:
    """Noise analysis of a recording CSV (docs/csv-import.md; its ``ref_*``
    columns may be left out): its longest static segment if it has a
    reference, else the whole recording, which must then be static. The
    samples must be uniformly spaced: the Allan deviation knows no gaps."""
    from analysis.segmentation import find_segments
    from common.errors import ConfigError
    from bench.recording import _line_of_row, read_recording, sample_rate

    progress = progress or Phases.silent()
    progress.phase(f"reading {Path(path).name}")
    rec = read_recording(path, reference=False)
    lo, hi, label = 0, len(rec.time), "the whole recording (no reference columns: taken as static)"
    if np.all(np.isfinite(rec.ref_rate)):
        static = [s for s in find_segments(rec.time, rec.ref_rate, rec.ref_force) if s.kind != "dynamic"]
        if not static:
            raise ConfigError(rec.path, None, "ref_gyro_*", "the reference shows no static segment to analyse the noise of")
        best = max(static, key=lambda s: s.stop - s.first)
        lo, hi, label = best.first, best.stop, f"static segment {best.start:.2f}-{best.end:.2f} s"
    dt = np.diff(rec.time[lo:hi])
    median = float(np.median(dt))
    off = _irregular(dt, median)
    if len(off):
        row = lo + int(off[0]) + 1
        raise ConfigError(rec.path, _line_of_row(Path(rec.path), row), "time_s",
                          f"{float(dt[off[0]]):.6g} s since the previous sample, against a median {median:.6g} s "
                          f"({len(off)} such interval(s)): the Allan deviation needs uniformly spaced samples; "
                          "analyse the pieces between the gaps separately")
    if hi - lo < MIN_SAMPLES:
        raise ConfigError(rec.path, None, "", f"{label} holds only {hi - lo} samples; too few for noise analysis")
    columns = np.column_stack([rec.gyro[lo:hi], rec.accel[lo:hi]])
    rate_hz = sample_rate(rec.time)
    del rec

    def channel(c: int) -> np.ndarray:
        return columns[:, c].copy()

    def measurement(c: int, y: np.ndarray) -> np.ndarray:
        return np.subtract(y, y.mean(), out=y)

    progress.count(len(CHANNELS), "channels")
    return analyse_channels("imu", label, rate_hz, hi - lo, channel, measurement, progress=progress)


def analyze_noise_recording(path, out_dir=None, dut: str = "recording", progress: Phases | None = None) -> NoiseAnalysis:
    """``bench noise RECORDING.csv``: write ``OUT/DUT/noise.json`` (OUT
    defaults to the CSV's path without ``.csv``); ``progress`` follows the phases."""
    from common.names import check_serial

    progress = progress or Phases.silent()
    check_serial(dut, "DUT serial (--dut)")
    r = noise_of_recording(path, progress)
    out = Path(out_dir) if out_dir is not None else Path(path).with_suffix("")
    progress.phase(f"writing {safe_filename(dut)}/noise.json")
    doc = noise_document(r, dut, f"recording:{Path(path).name}")
    json_path = write_json_atomic(out / safe_filename(dut) / "noise.json", doc)
    return NoiseAnalysis(**{**r.__dict__, "serial": dut, "path": json_path})


def _measurement(step, imu: str, lo: int, hi: int, c: int, model, ref, block: int = 1 << 20) -> np.ndarray:
    """Channel c of (compensated outputs - reference), computed in blocks."""
    z = np.empty(hi - lo)
    for start in range(lo, hi, block):
        stop = min(start + block, hi)
        omega, force = compensate(model, step.imu_column(imu, "gyro", start, stop), step.imu_column(imu, "accel", start, stop))
        z[start - lo : stop - lo] = omega[:, c] - ref.omega[c] if c < 3 else force[:, c - 3] - ref.force[c - 3]
    return z


def analyze_noise(path, out_dir=None, calibrations: dict[str, str] | None = None,
                  progress: Phases | None = None) -> list[NoiseAnalysis]:
    """Noise analysis of every IMU of a static run; writes ``OUT/SERIAL/noise.json``
    and the analysis ``noise/IMU``. ``progress`` follows the phases, counting
    the channels analysed."""
    progress = progress or Phases.silent()
    path = Path(path)
    out_dir = Path(out_dir) if out_dir is not None else run_folder(path)
    run_id, serials = run_identity(path)
    progress.phase("checking the run file")
    check_complete(path)
    progress.count(len(CHANNELS) * len(serials), "channels")
    results = []
    for imu, serial in serials.items():
        r = noise_of_imu(path, imu, (calibrations or {}).get(imu), progress=progress)
        progress.phase(f"writing {safe_filename(serial)}/noise.json")
        doc = noise_document(r, serial, run_id)
        json_path = write_json_atomic(out_dir / safe_filename(serial) / "noise.json", doc)
        write_analysis(path, "noise", imu, {"noise_json": json.dumps(doc), "software_version": __version__}, {
            "taus_s": r.allan.taus_s, "adev": r.allan.adev, "adev_low": r.allan.low, "adev_high": r.allan.high,
            "edf": r.allan.edf, "alpha": r.allan.alpha, "kalman_time_s": r.kalman.time_s,
            "kalman_estimate": r.kalman.estimate, "kalman_sigma": r.kalman.sigma,
            "fit_taus_s": r.fit_taus_s, "fit_adev": r.fit_adev,
        })
        results.append(NoiseAnalysis(**{**r.__dict__, "serial": serial, "path": json_path}))
    return results


def _number(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def noise_document(r: NoiseAnalysis, serial: str, run_id: str) -> dict:
    """Everything of a noise analysis as JSON, SI (``terms_si``) and the field's
    units (``summary``); a channel without a Gauss-Markov bias has null Kalman
    figures."""
    from reports.noise_summary import field_units, terms_si

    channels = {}
    for c, name in enumerate(CHANNELS):
        t = r.terms[c]
        si = terms_si(t)
        channels[name] = {
            "terms_si": si,
            "fit": {"chi2": t.chi2, "dof": t.dof, "taus_s": list(t.taus_s)},
            "correlation_time_acf_s": _number(r.acf_tau_s[c]),
            "kalman_convergence_s": _number(r.kalman.convergence_s[c]),
            "kalman_steady_sigma_si": _number(r.kalman.steady_sigma[c]),
            "residual_rms_before_si": float(r.residual_before[c]), "residual_rms_after_si": float(r.residual_after[c]),
            "summary": field_units(name, si),
        }
    return {
        "format": "bench-noise", "version": 2, "dut": serial, "run_id": run_id, "software_version": __version__,
        "step": r.step, "rate_hz": r.rate_hz, "duration_s": r.duration_s, "channels": channels,
    }
