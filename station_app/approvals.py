"""The tests an operator may start at this station: procedure and limits
pairs an engineer has approved, each checked against the station before the
app serves it.

An approvals file (YAML; relative paths from its own folder)::

    approved:
      - name: Quick calibration, tactical limits
        procedure: ../procedures/quick-calibration.yaml
        limits: ../reports/limits/tactical-mems.yaml
        approved_by: eng-kim          # who approved the pair (recorded with every run)

An operator picks an approved test by its position in this list; the
browser never names a file. A procedure that does not compile on the
station, or limits that do not load, refuse the whole file with the file,
line and field, and the app does not start.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from bench.plan import Plan, compile_plan
from bench.procedure import load_procedure
from bench.station import StationConfig
from common.errors import BenchError
from common.names import check_label
from common.yamlfile import load_file
from reports.limits import Limits, load_limits


@dataclass(frozen=True)
class Approved:
    """One approved test: ``key`` is its position in the file (what the browser sends)."""

    key: int
    name: str
    plan: Plan
    limits: Limits | None
    approved_by: str
    limits_path: str | None

    @property
    def estimated_s(self) -> float:
        return self.plan.estimated_duration


@dataclass(frozen=True)
class Approvals:
    path: str
    sha256: str
    tests: tuple[Approved, ...]

    def get(self, key) -> Approved:
        """The approved test ``key`` (its position: an int, or its digits), or BenchError: the operator can
        start nothing else (a boolean, a float, a path are refused)."""
        if isinstance(key, str) and key.isascii() and key.isdigit() and len(key) < 10:
            key = int(key)
        if isinstance(key, bool) or not isinstance(key, int) or not 0 <= key < len(self.tests):
            raise BenchError(f"test {str(key)[:40]!r}: not one of this station's approved tests "
                             f"(0-{len(self.tests) - 1})")
        return self.tests[key]


def load_approvals(path: str | Path, station: StationConfig) -> Approvals:
    """The approved tests of ``path`` for ``station``; every one is compiled and checked here."""
    root, text = load_file(path)
    folder = Path(path).resolve().parent
    entries = root.mapping(("approved",), ("approved",))["approved"].seq(min_items=1)
    tests = []
    for i, node in enumerate(entries):
        entry = node.mapping(("name", "procedure", "limits", "approved_by"), ("name", "procedure", "approved_by"))
        name = entry["name"].text()
        by = entry["approved_by"].text()
        for field, value in (("name", name), ("approved_by", by)):
            try:
                check_label(value, field)
            except BenchError as exc:
                raise entry[field].error(str(exc)) from None
        procedure = folder / entry["procedure"].text()
        try:
            plan = compile_plan(load_procedure(procedure), station)
        except BenchError as exc:
            raise entry["procedure"].error(f"{procedure} does not load: {exc}") from None
        if not plan.ok:
            raise entry["procedure"].error(f"{procedure} is refused on station {station.name}: "
                                           + "; ".join(str(v) for v in plan.violations[:3]))
        limits_path = None
        limits = None
        if entry.get("limits") is not None:
            limits_path = str(folder / entry["limits"].text())
            try:
                limits = load_limits(limits_path)
            except BenchError as exc:
                raise entry["limits"].error(f"{limits_path} does not load: {exc}") from None
        tests.append(Approved(i, name, plan, limits, by, limits_path))
    return Approvals(str(path), hashlib.sha256(text.encode()).hexdigest(), tuple(tests))
