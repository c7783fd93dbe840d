"""Acceptance: every measurement of every DUT against its limits, under a decision rule.

Per measurement the outcome is ``pass``, ``fail``, ``conditional`` (guarded
rule: the value's uncertainty band straddles a limit) or ``not measured``
(with the reason, and which analysis would measure it); a pass may also be
*marginal*. Per DUT and for the batch (docs/acceptance.md):

- ``aborted``: the operator stopped the run (Ctrl-C, a signal, a cancelled prompt);
- ``incomplete``: the run ended without completing for any other reason, an
  analysis the procedure declares left no result, a required measurement is
  missing, or nothing at all was measured;
- ``fail``: a measurement fails (this wins over incomplete: what was measured failed);
- ``conditional``: nothing fails or is missing, but a value's band straddles a limit;
- ``pass``: every measurement that counts was measured and passes;
- ``not evaluated``: no limits were given (a lab run).

Only ``pass`` and ``not evaluated`` leave the command's exit code 0.
:func:`evaluate` is pure given the run's stored analyses; storing and
verifying records is :mod:`bench.records`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

import yaml

from common.clock import utc_now
from common.errors import RunFileError
from reports.limits import TUR_WARNING, Limit, Limits
from reports.measurements import CALIBRATION, NOISE, values_of_calibration, values_of_noise
from reports.run_results import RunResults, analyses_digest

FORMAT, VERSION = "bench-acceptance", 2
ANALYSES = (CALIBRATION, NOISE)
SEVERITY = ("fail", "aborted", "incomplete", "conditional", "not evaluated", "pass")  # the batch takes the first found
EXIT_ZERO = ("pass", "not evaluated")
_MEASURED_BY = {
    CALIBRATION: "a calibration procedure (static positions and rate plateaus, such as procedures/calibration.yaml)",
    NOISE: "a long static recording with a noise analysis (such as procedures/static.yaml)",
}
_ANALYSE_WITH = {CALIBRATION: "bench analyze RUN.h5", NOISE: "bench noise RUN.h5"}


@dataclass(frozen=True)
class Measurement:
    """One limited quantity, in the limit's display unit. ``sigma`` is the
    standard uncertainty u, ``guard_band`` the w used, ``tur`` the test
    uncertainty ratio (half-tolerance / k u); ``note`` says why a value is
    not measured or conditional; ``counts`` whether a missing value keeps
    the DUT from passing."""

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
    guard_band: float | None
    marginal: bool
    tur: float | None
    tur_low: bool
    counts: bool
    note: str
    analysis: str
    limits_source: str


@dataclass(frozen=True)
class DutAcceptance:
    imu: str
    serial: str
    model: str
    outcome: str
    reasons: tuple[str, ...]
    measurements: tuple[Measurement, ...]

    def counts(self) -> dict[str, int]:
        out = {o: sum(m.outcome == o for m in self.measurements) for o in ("pass", "conditional", "fail", "not measured")}
        out["marginal"] = sum(m.marginal for m in self.measurements)
        return out


@dataclass(frozen=True)
class AcceptanceRecord:
    format: str
    version: int
    record_id: str
    previous_record_id: str | None
    outcome: str
    decision_rule: dict
    run_id: str
    run_status: str
    run_reason: str
    run_file: str
    run_file_sha256: str
    analyses: tuple[str, ...]
    analyses_sha256: str
    operator: str
    station_name: str
    station_sha256: str
    procedure_name: str
    procedure_sha256: str
    limits_name: str
    limits_model: str
    limits_path: str
    limits_sha256: str
    limits_text: str
    software_version: str
    run_started_utc: str
    run_ended_utc: str
    evaluated_utc: str
    duts: tuple[DutAcceptance, ...]

    def to_json(self) -> dict:
        return asdict(self)


def measurements_of_run(run: RunResults) -> dict[str, dict[str, tuple[float | None, float | None, str]]]:
    """{imu: {measurement name: (value SI or None, sigma SI or None, note)}} from the run's stored analyses."""
    out: dict[str, dict] = {}
    for imu, attrs in run.analyses.get(CALIBRATION, {}).items():
        out.setdefault(imu, {}).update(values_of_calibration(json.loads(attrs["calibration_json"]), attrs))
    for imu, attrs in run.analyses.get(NOISE, {}).items():
        out.setdefault(imu, {}).update(values_of_noise(json.loads(attrs["noise_json"])))
    return out


def declared_analyses(run: RunResults) -> tuple[str, ...]:
    """The analyses the run's procedure declares (its ``analyses:`` list). A
    stored procedure that cannot be read is refused: guessing "none" could
    turn a missing analysis into a pass."""
    try:
        doc = yaml.safe_load(run.procedure_text)
    except yaml.YAMLError:
        doc = None
    names = doc.get("analyses", ()) if isinstance(doc, dict) else None
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        raise RunFileError(f"{run.path}: the stored procedure's analyses cannot be read; the run cannot be evaluated")
    return tuple(n for n in names if n in ANALYSES)


def stop_outcome(status: str, reason: str, stopped_by: str | None = None) -> str | None:
    """``aborted`` if the operator stopped the run, ``incomplete`` if it ended
    without completing for another reason, None for a complete run.
    ``stopped_by`` is the run file's own word (``operator`` / ``fault``); files
    written before it existed are judged by their reason's wording."""
    if status == "complete":
        return None
    if stopped_by is None:
        stopped_by = "operator" if reason.startswith(("interrupted by the operator", "stopped by signal", "OperatorCancelled",
                                                      "the operator cancelled")) else "fault"
    return "aborted" if status == "aborted" and stopped_by == "operator" else "incomplete"


def _missing_note(limit: Limit, stopped: str | None, expected: set[str], present: set[str]) -> str:
    if stopped:
        return "not measured: the run did not complete"
    if limit.analysis not in expected:
        return f"not measured: this procedure runs no {limit.analysis} analysis; {_MEASURED_BY[limit.analysis]} measures it"
    if limit.analysis not in present:
        return f"not measured: the {limit.analysis} analysis left no result ({_ANALYSE_WITH[limit.analysis]} says why)"
    return f"not measured: the {limit.analysis} analysis has no value for it"


def _row(limit: Limit, measured: tuple, limits: Limits, stopped, expected, present) -> Measurement:
    value, sigma, note = measured
    if value is not None and not math.isfinite(value):
        value, note = None, "not measured: the analysis gave no finite value"
    if sigma is not None and not (math.isfinite(sigma) and sigma >= 0):
        sigma = None
    f = limit.unit_factor
    shown = [None if x is None else x / f for x in (limit.low, limit.high, limit.nominal, limit.tolerance)]
    if value is None:
        counts = limit.required or (limit.analysis in expected and not stopped)
        return Measurement(limit.name, None, None, limit.unit, limit.compare, *shown, "not measured", None, None, False, None,
                           False, counts, note or _missing_note(limit, stopped, expected, present), limit.analysis, limit.where)
    if sigma is None and limit.uncertain and limits.rule.rule == "guarded":
        # an estimate whose uncertainty is unknown cannot be judged with a guard band; w = 0 would pretend it is exact
        return Measurement(limit.name, value / f, None, limit.unit, limit.compare, *shown, "not measured", None, None, False,
                           None, False, True, "not measured: no uncertainty was estimated for it, so the guarded rule "
                           "cannot decide it", limit.analysis, limit.where)
    verdict = limit.evaluate(value, sigma, limits.rule)
    tur = limit.tur(sigma, limits.rule.k)
    return Measurement(limit.name, value / f, None if sigma is None else sigma / f, limit.unit, limit.compare, *shown,
                       verdict.outcome, verdict.margin / f, verdict.guard / f, verdict.marginal, tur,
                       tur is not None and tur < TUR_WARNING, True, verdict.detail, limit.analysis, limit.where)


def _dut_outcome(rows: list[Measurement], limits: Limits, stopped: str | None, run_reason: str,
                 expected: set[str], present: set[str]) -> tuple[str, tuple[str, ...]]:
    """The DUT's outcome and the reasons it is not a plain pass."""
    if stopped:
        return stopped, (f"the run did not complete: {run_reason or 'it was interrupted'}",)
    if not limits.limits:
        return "not evaluated", ("no limits were given",)
    def listed(names: list[str]) -> str:
        return ", ".join(names[:8]) + (" ..." if len(names) > 8 else "")

    reasons = []
    failed = [r.name for r in rows if r.outcome == "fail"]
    if failed:
        reasons.append(f"{len(failed)} measurement(s) fail: {listed(failed)}")
    lost = sorted(expected - present)
    reasons += [f"the procedure's {name} analysis left no result" for name in lost]
    missing = [r.name for r in rows if r.outcome == "not measured" and r.counts]
    if missing:
        reasons.append(f"{len(missing)} measurement(s) the limits ask for were not measured: {listed(missing)}")
    nothing = all(r.outcome == "not measured" for r in rows)
    if nothing:
        reasons.append("nothing the limits ask for was measured")
    conditional = [r.name for r in rows if r.outcome == "conditional"]
    if conditional:
        reasons.append(f"{len(conditional)} measurement(s) conditional (the guard band straddles a limit): {listed(conditional)}")
    if failed:
        return "fail", tuple(reasons)
    if lost or missing or nothing:
        return "incomplete", tuple(reasons)
    return ("conditional" if conditional else "pass"), tuple(reasons)


def worst(outcomes) -> str:
    outcomes = set(outcomes)
    return next((o for o in SEVERITY if o in outcomes), "not evaluated")


def evaluate(run: RunResults, limits: Limits, software_version: str, operator: str | None = None, record_id: str = "",
             previous_record_id: str | None = None) -> AcceptanceRecord:
    """Evaluate a stored run's analyses against ``limits`` under their decision
    rule; ``software_version`` is the evaluating software's, for the record."""
    a = run.attrs
    stopped = stop_outcome(run.status, str(a["abort_reason"]), a.get("stopped_by"))
    measured = measurements_of_run(run) if not stopped else {}
    present = {name for name in ANALYSES if run.analyses.get(name)} if not stopped else set()
    expected = set(declared_analyses(run)) | present
    duts = []
    for imu, serial in json.loads(a["dut_serials"]).items():
        values = measured.get(imu, {})
        rows = [_row(limit, values.get(limit.name, (None, None, "")), limits, stopped, expected, present) for limit in limits.limits]
        outcome, reasons = _dut_outcome(rows, limits, stopped, str(a["abort_reason"]), expected, present)
        duts.append(DutAcceptance(imu, serial, str(run.imus.get(imu, {}).get("model", "")), outcome, reasons, tuple(rows)))
    batch = worst(d.outcome for d in duts)
    return AcceptanceRecord(
        FORMAT, VERSION, record_id, previous_record_id, batch, limits.rule.to_json(), a["run_id"], run.shown_status,
        str(a["abort_reason"]), run.path, run.sha256, tuple(sorted(present)), analyses_digest(run.analyses, present),
        operator if operator is not None else a["operator"], a["station_name"], a["station_sha256"], a["procedure_name"],
        a["procedure_sha256"], limits.name, limits.model, limits.path, limits.sha256, limits.text, software_version,
        a["started_utc"], a["ended_utc"], utc_now(), tuple(duts),
    )
