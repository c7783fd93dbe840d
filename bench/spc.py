"""Statistical process control across units, from the results database.

:func:`study` gathers, for one limits set, the current acceptance record of
every run in a period (the newest record of the run under those limits),
and per measurement the values of every DUT in run order, split by station
or by the DUT's position on the fixture (its IMU name); it returns the
study as a JSON-ready document (``bench-spc`` version 1), which ``bench
spc`` prints, writes as ``spc.json`` and renders as ``spc.html``
(:mod:`reports.spc_report`). Values are in the unit the records hold them
in (the limits' display unit).

Yield, per unit (DUT serial) under those limits in the period: first-pass,
the share whose first record passed; final, the share whose newest did. A
``conditional`` outcome is not a pass. The same per group (a unit counts for
the station or position of its first record in the first-pass yield, of its
newest in the final yield) and per measurement (the share of units whose
first, or newest, record passed that measurement; units whose record lacks it
are not counted).
"""

from __future__ import annotations

import math
from collections import defaultdict
from fnmatch import fnmatchcase

from analysis.spc import RULES, capability, individuals_chart
from bench.db.queries import started_within
from bench.db.schema import measurements, record_duts, records, runs
from common.errors import BenchError

FORMAT, VERSION = "bench-spc", 1
BY = ("station", "position", "none")


def _finite(x):
    return None if x is None or not math.isfinite(x) else float(x)


def _interval(pair):
    return None if pair is None else [float(pair[0]), float(pair[1])]


def study(connection, limits_name: str | None = None, pattern: str = "*", by: str = "station",
          since: str | None = None, until: str | None = None, procedure: str | None = None,
          baseline: int | None = None, confidence: float = 0.95, reanalysis: str | None = None) -> dict:
    """The SPC study document (see the module docstring). ``limits_name``
    default: the limits most records of the period use; where its values
    changed within the period the newest record's judge (``limits_changed``
    names those measurements), a changed unit is refused. ``pattern``: a glob
    over measurement names; measurements without limits are left out.
    ``reanalysis``: study that re-analysis' records instead of the runs' own."""
    from sqlalchemy import func, select

    if by not in BY:
        raise BenchError(f"--by {by!r}: expected one of {', '.join(BY)}")
    period = started_within(since, until)
    if procedure:
        period.append(runs.c.procedure_name == procedure)
    period.append(records.c.reanalysis.is_(None) if reanalysis is None else records.c.reanalysis == reanalysis)
    used = (select(records.c.limits_name, func.count()).join(runs, runs.c.run_id == records.c.run_id)
            .where(records.c.limits_name != "(none)", *period).group_by(records.c.limits_name)
            .order_by(func.count().desc(), records.c.limits_name))
    found = connection.execute(used).all()
    if limits_name is None:
        if not found:
            raise BenchError("no acceptance record with limits in the results database for this period: "
                             "sign runs off with --limits first (bench run --limits, bench report --limits)")
        limits_name = found[0][0]
    elif limits_name not in [f[0] for f in found]:
        raise BenchError(f"no acceptance record under limits {limits_name!r} in this period; records there use: "
                         + (", ".join(f"{n} ({c})" for n, c in found) or "none"))

    q = (select(records.c.record_id, records.c.run_id, records.c.evaluated_utc, runs.c.started_utc, runs.c.station_name,
                record_duts.c.imu, record_duts.c.serial, record_duts.c.outcome)
         .join(runs, runs.c.run_id == records.c.run_id)
         .join(record_duts, record_duts.c.record_id == records.c.record_id)
         .where(records.c.limits_name == limits_name, *period)
         .order_by(runs.c.started_utc, runs.c.run_id, records.c.evaluated_utc, records.c.record_id))
    rows = connection.execute(q).all()
    current: dict[tuple[str, str], object] = {}  # (run, imu) -> its newest record under these limits
    by_unit: dict[str, list] = defaultdict(list)  # serial -> its records in order
    for r in rows:
        current[(r.run_id, r.imu)] = r
        by_unit[r.serial].append(r)
    units = len(by_unit)

    def group_of(r) -> str:
        return {"station": r.station_name, "position": r.imu, "none": "all"}[by]

    # a unit counts for the group of its first record in the first-pass yield, of its last in the final yield
    firsts, lasts = [v[0] for v in by_unit.values()], [v[-1] for v in by_unit.values()]

    def unit_passed(r) -> bool:
        return r.outcome == "pass"

    overall = _yield(firsts, lasts, unit_passed)
    first_pass, final = overall["first_pass"], overall["final"]
    group_yield = {key: _yield([r for r in firsts if group_of(r) == key], [r for r in lasts if group_of(r) == key],
                               unit_passed)
                   for key in sorted({group_of(r) for r in firsts + lasts})}

    chosen = {r.record_id for r in current.values()}
    m = (select(measurements.c.record_id, measurements.c.imu, measurements.c.name, measurements.c.value,
                measurements.c.unit, measurements.c.low, measurements.c.high, measurements.c.outcome)
         .where(measurements.c.record_id.in_(select(records.c.record_id).join(runs, runs.c.run_id == records.c.run_id)
                                             .where(records.c.limits_name == limits_name, *period))))
    values: dict[str, list] = defaultdict(list)
    limits: dict[str, tuple] = {}
    outcome_of: dict[tuple[str, str, str], str] = {}  # (record, imu, measurement) -> its outcome, in every record
    for v in connection.execute(m).all():
        if not fnmatchcase(v.name, pattern) or (v.low is None and v.high is None):
            continue
        outcome_of[(v.record_id, v.imu, v.name)] = v.outcome
        if v.record_id in chosen:
            values[v.name].append(v)
    order = {r.record_id: i for i, r in enumerate(sorted(current.values(), key=lambda r: (r.started_utc, r.run_id, r.imu)))}
    info = {(r.record_id, r.imu): r for r in current.values()}
    changed = []
    for name, vs in values.items():
        # one limits name may have been more than one file over time: one unit it must keep; the newest limits judge
        recorded_in = sorted({v.unit for v in vs})
        if len(recorded_in) > 1:
            raise BenchError(f"{name} is recorded in {' and '.join(recorded_in)} under limits {limits_name!r} in this period "
                             "(the limits file changed its unit): study one at a time with --since/--until")
        newest = max(vs, key=lambda v: order[v.record_id])
        limits[name] = (newest.unit, _finite(newest.low), _finite(newest.high))
        if len({(_finite(v.low), _finite(v.high)) for v in vs}) > 1:
            changed.append(name)

    out_measurements = []
    for name in sorted(values):
        unit, low, high = limits[name]
        points = sorted(values[name], key=lambda v: (order[v.record_id], v.imu))
        groups: dict[str, list] = defaultdict(list)
        for v in points:
            r = info[(v.record_id, v.imu)]
            key = {"station": r.station_name, "position": r.imu, "none": "all"}[by]
            groups[key].append({"run_id": r.run_id, "serial": r.serial, "started_utc": r.started_utc, "station": r.station_name,
                                "position": r.imu, "value": _finite(v.value)})
        out_groups = {}
        for key, pts in sorted(groups.items()):
            # a DUT the record could not measure (value None) is counted, not charted: chart indices are of the values
            shown = [p for p in pts if p["value"] is not None]
            x = [p["value"] for p in shown]
            chart = individuals_chart(x, baseline)
            out_groups[key] = {"capability": _capability(capability(x, low, high, confidence)),
                               "chart": None if chart is None else _chart(chart), "points": shown,
                               "missing": len(pts) - len(shown)}
        every = [p["value"] for g in out_groups.values() for p in g["points"]]

        def passed(r, name=name):
            return outcome_of.get((r.record_id, r.imu, name)) == "pass"

        measured_first = [r for r in firsts if (r.record_id, r.imu, name) in outcome_of]
        measured_last = [r for r in lasts if (r.record_id, r.imu, name) in outcome_of]
        for key, g in out_groups.items():
            g["yield"] = _yield([r for r in measured_first if group_of(r) == key],
                                [r for r in measured_last if group_of(r) == key], passed)
        out_measurements.append({"name": name, "unit": unit, "low": low, "high": high,
                                 "yield": _yield(measured_first, measured_last, passed),
                                 "capability": _capability(capability(every, low, high, confidence)),
                                 "groups": out_groups})
    return {"format": FORMAT, "version": VERSION, "limits_name": limits_name, "reanalysis": reanalysis, "by": by,
            "pattern": pattern,
            "since": since, "until": until, "procedure": procedure, "baseline": baseline, "confidence": confidence,
            "rules": {str(k): v for k, v in RULES.items()},
            "yield": {"units": units, "first_pass": first_pass, "final": final,
                      "first_pass_yield": first_pass / units if units else None, "final_yield": final / units if units else None,
                      "groups": group_yield},
            "records": len(chosen), "limits_changed": changed, "measurements": out_measurements}


def _yield(first: list, last: list, passed) -> dict:
    """First-pass and final yield of the units whose first records are ``first`` and last
    records ``last``; ``passed(record)`` says whether a record passed."""
    a, b = sum(map(passed, first)), sum(map(passed, last))
    return {"first_units": len(first), "first_pass": a, "first_pass_yield": a / len(first) if first else None,
            "final_units": len(last), "final": b, "final_yield": b / len(last) if last else None}


def _capability(c) -> dict:
    return {"n": c.n, "mean": _finite(c.mean), "std": _finite(c.std), "cp": c.cp, "cp_interval": _interval(c.cp_interval),
            "cpk": c.cpk, "cpk_interval": _interval(c.cpk_interval)}


def _chart(c) -> dict:
    return {"centre": c.centre, "sigma": c.sigma, "lower": c.lower, "upper": c.upper, "mr_centre": c.mr_centre,
            "mr_upper": c.mr_upper, "baseline": c.baseline, "signals": {str(k): list(v) for k, v in c.signals.items()}}

