"""Acceptance records on disk: immutable, versioned, sealed and verifiable.

Every evaluation of a run is a new record, ``RUN/records/RECORD_ID.json``,
created exclusively (an existing record is never replaced) and sealed with
``record_sha256``, the SHA-256 of its own canonical JSON without that
field. Each record names the one before it (``previous_record_id``); the
newest is the run's current record, copied to ``RUN/report.json`` for tools
that want one fixed path. A record holds the SHA-256 of the run file, of
the stored analysis results and of the limits text (which it embeds), so
:func:`verify` can tell whether anything it relied on has changed since.
"""

from __future__ import annotations

import hashlib
import json
import uuid
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from bench.runstore import analysis_digest, file_sha256, run_folder
from common.errors import BenchError
from common.files import create_new, json_text, write_json_atomic
from reports.acceptance import FORMAT, AcceptanceRecord

CURRENT = "report.json"
LEGACY_PREFIX = "0-version-1-"  # sorts before every record id, as a version-1 record is older than all of them
_VERIFIED = ("record_sha256", "run_file", "run_file_sha256", "analyses_sha256", "limits_sha256", "limits_text")  # verify reads these


def records_folder(run_path: str | Path) -> Path:
    return run_folder(run_path) / "records"


def new_record_id() -> str:
    """Sortable by creation time (microseconds) and unique (random suffix)."""
    return datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ") + "-" + uuid.uuid4().hex[:6]


def seal_digest(document: dict) -> str:
    """SHA-256 of the record's canonical JSON (sorted keys, no spaces) without ``record_sha256``."""
    body = {k: v for k, v in document.items() if k != "record_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()).hexdigest()


@dataclass(frozen=True)
class StoredRecord:
    path: Path
    record_id: str
    evaluated_utc: str
    outcome: str
    limits_name: str
    rule: str
    problem: str = ""  # why the file could not be read as a record


def list_records(run_path: str | Path) -> list[StoredRecord]:
    """The run's records, oldest first (unreadable files listed with their problem)."""
    folder = records_folder(run_path)
    out = []
    for f in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
            if doc.get("version") == 1:  # before 0.2: no id, no rule, no seal
                out.append(StoredRecord(f, f.stem, str(doc["evaluated_utc"]), str(doc["outcome"]), str(doc["limits_name"]),
                                        "simple (version 1, unsealed)"))
                continue
            rule = doc["decision_rule"]
            out.append(StoredRecord(f, str(doc["record_id"]), str(doc["evaluated_utc"]), str(doc["outcome"]),
                                    str(doc["limits_name"]), f"{rule['rule']} k={rule['k']:g}" if rule["rule"] == "guarded" else rule["rule"]))
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            out.append(StoredRecord(f, f.stem, "", "", "", "", f"unreadable: {type(exc).__name__}: {exc}"))
    return out


def latest_record_id(run_path: str | Path) -> str | None:
    valid = [r for r in list_records(run_path) if not r.problem]
    return valid[-1].record_id if valid else None


def store_record(record: AcceptanceRecord, run_path: str | Path) -> Path:
    """Create the record's file (never replacing one), then make it the current
    record. Raises :class:`common.files.OutputError` if the record could not be
    stored; nothing is left written then (a record whose copy as the current
    one failed is taken back, so the record and report.json never disagree)."""
    _keep_version_1(run_path)
    document = record.to_json()
    document["record_sha256"] = seal_digest(document)
    path = create_new(records_folder(run_path) / f"{record.record_id}.json", json_text(document).encode("utf-8"))
    try:
        write_json_atomic(run_folder(run_path) / CURRENT, document)
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    return path


def _keep_version_1(run_path: str | Path) -> None:
    """Before 0.2 the only record was ``report.json``, replaced by each report:
    move such a record into ``records/`` (first, by name) before a new one replaces it."""
    current = run_folder(run_path) / CURRENT
    try:
        doc = json.loads(current.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    if isinstance(doc, dict) and doc.get("format") == FORMAT and doc.get("version") == 1:
        stamp = "".join(c for c in str(doc.get("evaluated_utc", "")) if c.isalnum())
        create_new(records_folder(run_path) / f"{LEGACY_PREFIX}{stamp}.json", current.read_bytes())


@dataclass(frozen=True)
class Check:
    what: str
    ok: bool
    detail: str


def _run_file(document: dict, record_path: Path) -> Path | None:
    """The run file a record names, or the one beside its folder (a moved run folder)."""
    named = Path(document.get("run_file", ""))
    folder = record_path.resolve().parent  # RUN/records/ID.json or RUN/report.json
    beside = (folder.parent if folder.name == "records" else folder).with_suffix(".h5")
    for candidate in (named, beside):
        if candidate.is_file():
            return candidate
    return None


def verify(record_path: str | Path) -> list[Check]:
    """Check a record's seal and that the run file, the analyses and the limits
    it relied on are unchanged."""
    record_path = Path(record_path)
    try:
        document = json.loads(record_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BenchError(f"{record_path}: not a readable JSON record ({exc})") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise BenchError(f"{record_path}: not an acceptance record (format is not {FORMAT!r})")
    if "record_sha256" not in document:
        raise BenchError(f"{record_path}: a version {document.get('version')} record carries no seal (record_sha256); "
                         "records written before version 2 cannot be verified")
    bad = [k for k in _VERIFIED if not isinstance(document.get(k), str)]
    if bad:
        raise BenchError(f"{record_path}: not a valid record: {', '.join(bad)} missing or not text")
    checks = []
    try:
        sealed = seal_digest(document) == document["record_sha256"]
    except ValueError:  # NaN or infinity: not JSON, so not a record this bench wrote
        sealed = False
    checks.append(Check("record seal", sealed, "record_sha256 matches its content" if sealed else
                        "the record's content does not match record_sha256: it was altered after it was written"))
    run = _run_file(document, record_path)
    if run is None:
        checks.append(Check("run file", False, f"not found at {document.get('run_file')} nor beside the record's folder"))
    else:
        same = file_sha256(run) == document["run_file_sha256"]
        checks.append(Check("run file", same, f"{run}: SHA-256 {'matches' if same else 'differs from the record'}"))
        try:
            digest = analysis_digest(run, document.get("analyses") or ())
        except BenchError as exc:
            checks.append(Check("analyses", False, str(exc)))
        else:
            same = digest == document["analyses_sha256"]
            checks.append(Check("analyses", same, "the stored analysis results " + ("match" if same else "differ from what the record relied on")))
    text = document.get("limits_text", "")
    same = hashlib.sha256(text.encode()).hexdigest() == document["limits_sha256"]
    checks.append(Check("limits", same, "the embedded limits text matches limits_sha256" if same else
                        "the embedded limits text does not match limits_sha256"))
    limits_file = Path(str(document.get("limits_path") or ""))
    if document.get("limits_path") and limits_file.is_file():
        try:
            now = hashlib.sha256(limits_file.read_bytes()).hexdigest() == document["limits_sha256"]
        except OSError:
            now = False
        checks.append(Check("limits file", True, f"{limits_file} " + ("is unchanged" if now else
                            "has changed since (the record keeps the text it was judged by)")))
    return checks
