"""Acceptance records: every measurement of every DUT against its limits.

The record (``report.json``) is the production line's sign-off: per DUT each
limited measurement with value, sigma, unit, limits, outcome (pass / marginal
/ fail / not measured) and margin, the DUT's outcome, and the batch outcome;
identity and traceability (serials, operator, station, software version,
SHA-256 of the procedure, station and limits texts and of the run file, UTC
times). It is written atomically; :func:`write_record` raising means nothing
was stored and nothing may be shown as passed.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from bench import __version__
from bench.runstore import file_sha256, read_analysis, read_run_info, utc_now
from reports.calibration_file import write_json_atomic
from reports.limits import Limits

FORMAT, VERSION = "bench-acceptance", 1
_AXES = "xyz"
_CHANNEL_TERMS = {
    "noise_density": ("noise_density_si", "random_walk_sigma", math.sqrt(2.0)),
    "angle_random_walk": ("random_walk", "random_walk_sigma", 1.0),
    "velocity_random_walk": ("random_walk", "random_walk_sigma", 1.0),
    "bias_instability": ("bias_instability", "bias_instability_sigma", 1.0),
    "gauss_markov_sigma": ("gm_sigma", "gm_sigma_sigma", 1.0),
    "gauss_markov_tau": ("gm_tau", "gm_tau_sigma", 1.0),
}


@dataclass(frozen=True)
class Measurement:
    """One limited quantity, in the limit's display unit."""

    name: str
    value: float | None
    sigma: float | None
    unit: str
    compare: str
    low: float | None
    high: float | None
    nominal: float | None
    tolerance: float | None
    outcome: str
    margin: float | None
    limits_source: str


@dataclass(frozen=True)
class DutAcceptance:
    imu: str
    serial: str
    outcome: str
    measurements: tuple[Measurement, ...]


@dataclass(frozen=True)
class AcceptanceRecord:
    format: str
    version: int
    outcome: str
    run_id: str
    run_status: str
    run_file: str
    run_file_sha256: str
    operator: str
    station_name: str
    station_sha256: str
    procedure_name: str
    procedure_sha256: str
    limits_name: str
    limits_path: str
    limits_sha256: str
    software_version: str
    run_started_utc: str
    run_ended_utc: str
    evaluated_utc: str
    duts: tuple[DutAcceptance, ...]

    def to_json(self) -> dict:
        return asdict(self)


def measurements_of_run(path) -> dict[str, dict[str, tuple[float, float | None]]]:
    """{imu: {measurement name: (value SI, sigma SI or None)}} from the run's stored analyses."""
    out: dict[str, dict] = {}
    for imu, attrs in read_analysis(path, "calibration").items():
        doc = json.loads(attrs["calibration_json"])
        m = out.setdefault(imu, {})
        for triad, key in (("accel", "accelerometer"), ("gyro", "gyroscope")):
            t = doc[key]
            k, ks = np.array(t["matrix"]), None if t["matrix_sigma"] is None else np.array(t["matrix_sigma"])
            for i, ax in enumerate(_AXES):
                m[f"{triad}.bias.{ax}"] = (t["bias"][i], t["bias_sigma"][i])
                m[f"{triad}.bias_sigma.{ax}"] = (t["bias_sigma"][i], None)
                m[f"{triad}.residual.{ax}"] = (attrs[f"{triad}_residual_after"][i], None)
                if ks is not None:
                    m[f"{triad}.scale_factor.{ax}"] = (k[i, i] - 1.0, ks[i, i])
                    m[f"{triad}.scale_factor_sigma.{ax}"] = (ks[i, i], None)
                    for j, bx in enumerate(_AXES):
                        if i != j:
                            m[f"{triad}.misalignment.{ax}{bx}"] = (k[i, j], ks[i, j])
                            m[f"{triad}.misalignment_sigma.{ax}{bx}"] = (ks[i, j], None)
            if triad == "gyro" and t.get("g_sensitivity_sigma") is not None:
                g, gs = np.array(t["g_sensitivity"]), np.array(t["g_sensitivity_sigma"])
                for i, ax in enumerate(_AXES):
                    m[f"gyro.g_sensitivity.{ax}"] = (g[i, i], gs[i, i])
                    m[f"gyro.g_sensitivity_sigma.{ax}"] = (gs[i, i], None)
    for imu, attrs in read_analysis(path, "noise").items():
        doc = json.loads(attrs["noise_json"])
        m = out.setdefault(imu, {})
        for channel, c in doc["channels"].items():
            triad, ax = channel.split("_")
            terms = c["terms_si"]
            for name, (field, sigma_field, factor) in _CHANNEL_TERMS.items():
                value = c[field] if field in c else terms[field]
                m[f"{triad}.{name}.{ax}"] = (value, terms[sigma_field] * factor if terms.get(sigma_field) else None)
    return out


def _combine(outcomes) -> str:
    outcomes = list(outcomes)
    if "fail" in outcomes:
        return "fail"
    return "marginal" if "marginal" in outcomes else "pass"


def evaluate(path, limits: Limits, operator: str | None = None) -> AcceptanceRecord:
    """Evaluate a stored run's analyses against ``limits``. A run that did not
    complete is ``aborted`` whatever was measured."""
    info = read_run_info(path)
    a = info.attrs
    measured = measurements_of_run(path) if info.status == "complete" else {}
    serials = json.loads(a["dut_serials"])
    duts = []
    for imu, serial in serials.items():
        values = measured.get(imu, {})
        rows = []
        for limit in limits.limits:
            value, sigma = values.get(limit.name, (None, None))
            outcome, margin = limit.evaluate(value)
            shown = [None if x is None else x / limit.unit_factor
                     for x in (value, sigma, limit.low, limit.high, limit.nominal, limit.tolerance, margin)]
            rows.append(Measurement(limit.name, *shown[:2], limit.unit, limit.compare, *shown[2:6], outcome, shown[6],
                                    limit.where))
        if info.status != "complete":
            outcome = "aborted"
        else:
            outcome = _combine(r.outcome for r in rows) if rows else "not evaluated"
        duts.append(DutAcceptance(imu, serial, outcome, tuple(rows)))
    if info.status != "complete":
        batch = "aborted"
    else:
        batch = _combine(d.outcome for d in duts) if limits.limits else "not evaluated"
    return AcceptanceRecord(
        FORMAT, VERSION, batch, a["run_id"], info.shown_status, str(path), file_sha256(path),
        operator if operator is not None else a["operator"], a["station_name"], a["station_sha256"], a["procedure_name"],
        a["procedure_sha256"], limits.name, limits.path, limits.sha256, __version__, a["started_utc"], a["ended_utc"],
        utc_now(), tuple(duts),
    )


def write_record(record: AcceptanceRecord, path: str | Path) -> Path:
    """Store the record atomically (write, fsync, rename); raises if it could not be stored."""
    return write_json_atomic(path, record.to_json())
