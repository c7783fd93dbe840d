"""After a run: the procedure's analyses, then the sign-off (an acceptance
record stored first, then the HTML certificate), as structured outcomes.

The CLI prints them (``bench run``, ``bench report``, ``bench import``); an
operator station can show them. Nothing here prints.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from analysis.deterministic import NotEnoughData
from bench import __version__
from bench.analyze import DutCalibration, analyze_run
from bench.records import latest_record_id, new_record_id, store_record
from bench.runstore import is_being_written, read_run_results, run_folder
from common.errors import BenchError
from reports.acceptance import EXIT_ZERO, AcceptanceRecord, evaluate
from reports.html_report import write_report
from reports.limits import NO_LIMITS, Limits

if TYPE_CHECKING:
    from bench.noise import NoiseAnalysis

ANALYSES = ("calibration", "noise")  # in their order of dependence


@dataclass(frozen=True)
class AnalysisOutcome:
    """One declared analysis of a run: its results per DUT, or why it left none."""

    name: str
    results: tuple[DutCalibration, ...] | tuple[NoiseAnalysis, ...] = ()
    refused: str = ""  # "cannot calibrate: ..." / "cannot analyse the noise: ...": why there is no result

    @property
    def ok(self) -> bool:
        return not self.refused


@dataclass(frozen=True)
class SignOff:
    """An evaluation of a run against limits. ``record_path`` is None when the
    record could not be stored (``failure`` says why; no result is valid);
    ``report_path`` None when the certificate could not be written."""

    record: AcceptanceRecord
    record_path: Path | None
    report_path: Path | None = None
    failure: str = ""

    @property
    def accepted(self) -> bool:
        """The record is stored, the certificate written, and the batch passes (or has no limits)."""
        return self.report_path is not None and self.record.outcome in EXIT_ZERO


def after_run(status: str, analyses, limits: Limits | None) -> tuple[tuple[str, ...], bool]:
    """What follows a run that ended ``status``: the declared ``analyses`` to
    run (only after a complete run), and whether to sign it off (with limits
    always, an aborted run's record included; without, after analyses)."""
    names = tuple(analyses) if status == "complete" else ()
    return names, limits is not None or bool(names)


def analyse(path, names, progress=None) -> list[AnalysisOutcome]:
    """Run the declared analyses ``names`` of a complete run. One the data
    refuse is reported and the others still run: the record then says which
    declared analysis left no result. ``progress``: a
    :class:`bench.progress.Phases` the analyses report to."""
    steps = {"calibration": lambda: analyze_run(path, progress=progress), "noise": lambda: _noise(path, progress)}
    outcomes = []
    for name in ANALYSES:
        if name not in names:
            continue
        try:
            outcomes.append(AnalysisOutcome(name, tuple(steps[name]())))
        except NotEnoughData as exc:
            outcomes.append(AnalysisOutcome(name, refused=f"cannot calibrate: {exc}"))
        except BenchError as exc:
            outcomes.append(AnalysisOutcome(name, refused=f"cannot analyse the {name}: {exc}"))
    return outcomes


def _noise(path, progress):
    from bench.noise import analyze_noise  # imported when asked for: the Allan and Kalman code cost 0.5 s to import

    return analyze_noise(path, progress=progress)


def refuse_live(path: Path, doing: str) -> None:
    """Refuse (BenchError) a run file another process is still writing."""
    if is_being_written(path):
        raise BenchError(f"{path}: the run is still being written by another process; {doing} it once it has ended")


def sign_off(path, limits: Limits | None, operator: str | None) -> SignOff:
    """Evaluate the run, store the new acceptance record (exclusively, first),
    then write report.html. A record that cannot be stored leaves the run
    file and every earlier record as they were; a certificate that cannot be
    written leaves none (an older one must not pass for this record's)."""
    path = Path(path)
    refuse_live(path, "report on")
    run = read_run_results(path)
    record = evaluate(run, limits or NO_LIMITS, __version__, operator, new_record_id(), latest_record_id(path))
    try:
        stored = store_record(record, path)
    except BenchError as exc:
        return SignOff(record, None, failure=f"the acceptance record could not be stored: {exc}")
    try:
        html = write_report(run, record, run_folder(path), stored.with_suffix(".html"))
    except BenchError as exc:
        (run_folder(path) / "report.html").unlink(missing_ok=True)
        return SignOff(record, stored, failure=f"the record is stored, but the HTML report could not be written: {exc}")
    return SignOff(record, stored, html)
