"""The ``bench`` command line: run, plan, analyze, import, noise, report, export, runs, show, replay, simulate."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import traceback
from pathlib import Path
from typing import TYPE_CHECKING

from bench import __version__
from bench.faults import FAULT_KINDS
from common.errors import BenchError, PlanRefused
from common.names import check_label, check_serial
from common.process import exit_now

if TYPE_CHECKING:
    from bench.plan import Plan

log = logging.getLogger("bench")

EXIT_OK, EXIT_ABORTED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _compile(args) -> Plan:
    # imported here, as every command's own modules are: `bench --help` and `bench show` need no scipy
    from bench.plan import compile_plan
    from bench.procedure import load_procedure
    from bench.station import load_station

    station = load_station(args.station)
    return compile_plan(load_procedure(args.procedure), station)


def cmd_plan(args) -> int:
    plan = _compile(args)
    names = plan.station.table.axis_names
    print(f"procedure {plan.procedure.name} ({plan.procedure.path}) on station {plan.station.name} ({plan.station.path})")
    print(f"{'#':>4}  {'start':>9}  {'length':>8}  {'record':>8}  {'kind':<11}  {'name':<28}  command")
    for s in plan.steps:
        print(f"{s.index:>4}  {_duration(s.estimated_start):>9}  {s.estimated_duration:7.1f}s  {s.record:7.1f}s  {s.kind:<11}  "
              f"{s.name[:28]:<28}  {s.describe(names)}")
    print(f"{len(plan.steps)} steps, estimated duration {_duration(plan.estimated_duration)} "
          f"({plan.estimated_duration:.0f} s)")
    for w in _plan_warnings(plan):
        print(f"warning: {w}")
    if {"calibration", "noise"} & set(plan.procedure.analyses):
        _print_budget(plan, args.noise, args.limits)
    elif args.noise or args.limits:
        print("this procedure runs no analysis (analyses: [calibration] or [noise]): there is nothing to predict")
    if plan.violations:
        print(f"\n{len(plan.violations)} limit violation(s); this procedure will not run on this station:")
        for v in plan.violations:
            print(f"  {v}")
        return EXIT_USAGE
    print("no limit violations")
    return EXIT_OK


def _print_budget(plan: Plan, noise_path: str | None, limits_path: str | None) -> None:
    from bench.budget import budget_table, decision_at_limit, noise_models, plan_budget, plan_noise_budget
    from reports.limits import load_limits

    limits = load_limits(limits_path) if limits_path else None
    noise = noise_models(plan, noise_path)
    if limits:
        print(f"\nagainst limits {limits.name} ({limits_path}); decision rule {decision_at_limit(limits.rule)}")

    def show(title: str, budgets: dict, describe) -> None:
        print(f"\npredicted 1-sigma of {title}; docs/test-design.md)")
        for name, budget in budgets.items():
            if isinstance(budget, str):
                print(f"{name}: no prediction: {budget}")
                continue
            print(f"{name}: noise from {noise[name].source}; {describe(budget)}")
            for note in noise[name].notes:
                print(f"  note: {note}")
            print("\n".join(budget_table(budget, limits)))

    if "calibration" in plan.procedure.analyses:
        show("the calibration (propagated exactly through its fits, before anything moves", plan_budget(plan, noise),
             lambda b: f"{b.n_static} static and {b.n_dynamic} rate steps; "
                       f"AR(1) tau expected: accel {b.tau['accel']:.3g} s, gyro {b.tau['gyro']:.3g} s")
    if "noise" in plan.procedure.analyses:
        show("the noise analysis's terms (its Allan-variance fit at the model's expected Allan variances",
             plan_noise_budget(plan, noise), lambda b: f"a static record of {b.record_s:g} s at {b.rate_hz:g} Hz")


def cmd_design(args) -> int:
    from bench.budget import budget_table, noise_models, over_temperature
    from bench.design import Designer, drivers, procedure_text
    from common.files import create_new
    from reports.limits import load_limits

    if not (1.0 <= args.target_tur <= 1000.0):
        raise BenchError(f"--target-tur {args.target_tur}: expected 1 to 1000 (a test uncertainty ratio, e.g. 4)")
    plan = _compile(args)
    if plan.violations:
        raise BenchError(f"{args.procedure}: refused on station {plan.station.name} ({plan.violations[0]}); "
                         "bench plan lists why")
    if "calibration" not in plan.procedure.analyses:
        raise BenchError(f"{args.procedure}: runs no calibration (analyses: [calibration]); there is nothing to design for")
    if why := over_temperature(plan):
        raise BenchError(f"{args.procedure}: {why}, so there is nothing to design with")
    limits = load_limits(args.limits)
    noise = noise_models(plan, args.noise)
    missing = [f"{name}: {why}" for name, why in noise.items() if isinstance(why, str)]
    if missing:
        raise BenchError("no noise model to design with: " + "; ".join(missing))
    if args.out and Path(args.out).exists():
        raise BenchError(f"--out {args.out}: exists already and is never replaced; give a new file name")
    print(f"designing {plan.procedure.name} ({_duration(plan.estimated_duration)}) on station {plan.station.name} "
          f"for limits {limits.name}, target TUR {args.target_tur:g}:1 ...", flush=True)
    designer = Designer(plan.procedure, plan.station, noise, limits, args.target_tur)
    found = designer.run()
    saved = plan.estimated_duration - found.duration
    d = found.design
    print(f"tuned: {_duration(found.duration)} ({found.duration:.0f} s) against {_duration(plan.estimated_duration)} "
          f"({plan.estimated_duration:.0f} s): " + (f"{saved:.0f} s ({100 * saved / plan.estimated_duration:.0f} %) less"
                                                     if saved >= 0 else f"{-saved:.0f} s more") + " table time")
    print(f"  static records x{d.static:.3g}, rate records x{d.rate:.3g} (rate steps rounded up to whole revolutions "
          f"where the procedure asks); {len(found.plan.steps)} steps ({len(plan.steps)} before); "
          f"{designer.evaluations} candidates compiled")
    for family, size in zip(designer.fams, d.sizes):
        if size != family.sizes[0]:
            first = plan.procedure.steps[family.members[0]].name
            unit = "positions" if family.kind == "position" else "rate magnitudes (both signs)"
            print(f"  family from '{first}': {size} of {family.sizes[0]} {unit}")
    print("parameters that set the time (predicted sigma / the largest that meets its target):")
    for name, ratio, why in drivers(found)[:8]:
        print(f"  {name:<24} {ratio:.2f}  ({why})")
    for name, budget in found.budgets.items():
        print(f"{name}:")
        for line in budget_table(budget, limits):
            print(line)
    if args.out:
        note = (f"Tuned by bench design from {plan.procedure.path} for limits {limits.name} ({args.limits}),\n"
                f"target TUR {args.target_tur:g}:1, on station {plan.station.name}: {found.duration:.0f} s "
                f"(the original {plan.estimated_duration:.0f} s). docs/test-design.md")
        create_new(args.out, procedure_text(found.plan.procedure, note).encode())
        print(f"tuned procedure -> {args.out} (bench plan {args.out} --limits {args.limits} shows its budget)")
    return EXIT_OK


def _plan_warnings(plan: Plan) -> list[str]:
    """What the plan's own checks warn of, and what its analyses will not be
    able to determine from these steps (said before anything moves)."""
    from bench.coverage import calibration_coverage

    found = list(plan.warnings)
    if "calibration" in plan.procedure.analyses:
        found += [f"calibration: {w}" for w in calibration_coverage(plan)]
    return found


def cmd_run(args) -> int:
    from dataclasses import replace

    from bench.db.live import LiveRows
    from bench.operator import AutoOperator, OperatorCancelled, TerminalOperator, ask_serial, resolve_serials
    from bench.progress import Progress
    from bench.runner import run_plan

    if args.resume:
        return _resume(args)
    if not args.procedure:
        raise BenchError("bench run needs a procedure file (or --resume RUN.h5)")
    plan = _compile(args)
    if not plan.ok:
        raise PlanRefused(list(plan.violations))
    limits = _load_limits(args.limits)
    for w in _plan_warnings(plan):
        print(f"warning: {w}", file=sys.stderr)
    config = plan.station
    interactive = not config.simulated and sys.stdin.isatty()
    try:
        serials = resolve_serials(config, args.dut, ask_serial if interactive and not args.dut else None)
    except OperatorCancelled as exc:
        return _cancelled_before_start(plan, args, limits, str(exc))
    config = replace(config, imus=tuple(replace(imu, serial=s) for imu, s in zip(config.imus, serials)))
    plan = replace(plan, station=config)
    has_prompts = any(s.kind == "prompt" for s in plan.steps)
    if not config.simulated and has_prompts and not args.yes and not sys.stdin.isatty():
        raise BenchError("the procedure has prompts but there is no terminal to answer them; use --yes to answer them automatically")
    operator = AutoOperator() if config.simulated or args.yes else TerminalOperator()
    # forked before the helper, which must not hold a pipe of the helper's
    live = LiveRows(args.db, args.out, real_time=not config.simulated)
    helper = _post_run_helper(args, plan, limits)
    progress = Progress(len(plan.steps), plan.estimated_duration, enabled=not args.quiet)
    try:
        outcome = run_plan(plan, args.out, operator, seed=args.seed, operator_name=args.operator or "",
                           subscribers=(progress, live))
    except BaseException:
        if helper is not None:
            helper.cancel()
        raise
    finally:  # the line ends before anything else is printed, even when the run raised
        progress.close()
        live.close()
    if helper is not None and not outcome.file_broken:
        code = helper.hand_over(outcome)
        if code is not None:
            return code
    elif helper is not None:
        helper.cancel()
    return _ended(plan, outcome, limits, args.operator, args.quiet, args.db)


def _resume(args) -> int:
    from bench.db.live import LiveRows
    from bench.operator import AutoOperator, TerminalOperator
    from bench.progress import Progress, step_number
    from bench.resume import resume_point
    from bench.runner import run_plan

    point = resume_point(args.resume, args.procedure, args.station, args.dut)
    plan = point.plan
    limits = _load_limits(args.limits)
    simulated = plan.station.simulated
    operator = AutoOperator() if simulated or args.yes else TerminalOperator()
    first, n = point.first_step, len(plan.steps)
    stored = f"steps 0-{first - 1} are" if first > 1 else "step 0 is"
    if first >= n:
        print(f"finishing run {point.run_id}: all {n} steps are stored; the table is stopped and the run marked complete",
              file=sys.stderr)
    else:
        print(f"resuming run {point.run_id} at {step_number(first, n)}"
              + (f"; {stored} stored and re-simulated first, unrecorded" if simulated and first else ""), file=sys.stderr)
    progress = Progress(len(plan.steps), plan.estimated_duration, enabled=not args.quiet)
    live = LiveRows(args.db, point.path.parent, real_time=not simulated)
    try:
        outcome = run_plan(plan, None, operator, operator_name=args.operator or "", subscribers=(progress, live),
                           resume=point)
    finally:
        progress.close()
        live.close()
    return _ended(plan, outcome, limits, args.operator, args.quiet, args.db)


def cmd_replay(args) -> int:
    from bench.operator import AutoOperator
    from bench.progress import Progress
    from bench.analyze import source_sessions
    from bench.recording_import import is_imported, replay_import
    from bench.replay import prepare_replay
    from bench.runner import run_plan
    from bench.runstore import require_intact

    limits = _load_limits(args.limits)
    if is_imported(args.run):
        if args.procedure:
            raise BenchError(f"{args.run}: an imported recording has no procedure to change; its replay imports its "
                             "stored samples again")
        require_intact(args.run, "replayed")
        path, imported = replay_import(args.run, args.out or str(Path(args.run).parent), __version__)
        return _after_import(args.run, path, imported, limits, None, "replayed", args.quiet, args.db)
    plan, station = prepare_replay(args.run, args.procedure)
    if not plan.ok:
        raise PlanRefused(list(plan.violations))
    src = station.source
    out = args.out or str(Path(args.run).parent)
    progress = Progress(len(plan.steps), plan.estimated_duration, enabled=not args.quiet)
    attrs = {"replay_source_run_id": src.run_id, "replay_source_sha256": src.sha256, "replay_source_path": str(src.path)}
    if not args.procedure:  # the source's steps, numbered as there: its sessions carry over to the calibration
        attrs["replay_source_sessions"] = json.dumps(source_sessions(src.path))
    try:
        outcome = run_plan(plan, out, AutoOperator(), seed=src.seed, station=station, subscribers=(progress,), mode="replay",
                           attrs=attrs)
    finally:
        progress.close()
    return _ended(plan, outcome, limits, None, args.quiet, args.db)


def _post_run_helper(args, plan, limits):
    """A :class:`bench.postrun.PostRun` for the analyses and report after
    the run, when there are any and the CLI runs as the ``bench`` command."""
    if not args.post_run_helper or not (plan.procedure.analyses or limits is not None):
        return None
    from bench.postrun import PostRun

    modules = ("bench.pipeline", "bench.db.sync") + (("bench.noise",) if "noise" in plan.procedure.analyses else ())
    return PostRun(lambda outcome: _handled(lambda: _ended(plan, outcome, limits, args.operator, args.quiet, args.db),
                                            args.debug),
                   modules)


def _ended(plan, outcome, limits, operator: str | None, quiet: bool = False, db: str | None = None) -> int:
    """After ``run_plan``. A run file whose writes failed even in the room kept
    for the end cannot be closed: HDF5 would crash the process doing so, or at
    exit; the process then ends here without HDF5's teardown, the file as it
    was on disk (its complete steps intact, ``bench run --resume`` once there
    is room)."""
    if not outcome.file_broken:
        code = _after_run(plan, outcome, limits, operator, quiet)
        _to_database(db, outcome.path)
        return code
    result = outcome.result
    print(f"run {outcome.run_id}: {result.status}, {result.steps_completed}/{len(plan.steps)} steps -> {outcome.path}")
    print(f"reason: {result.reason}; the run file could not be completed: its complete steps are kept, "
          f"bench run --resume {outcome.path} continues it once there is room", file=sys.stderr)
    exit_now(EXIT_ABORTED)


def _after_run(plan, outcome, limits, operator: str | None, quiet: bool = False) -> int:
    """Print the outcome; on a complete run, the procedure's analyses and the report."""
    from bench.pipeline import after_run

    result = outcome.result
    print(f"run {outcome.run_id}: {result.status}, {result.steps_completed}/{len(plan.steps)} steps -> {outcome.path}")
    code = EXIT_OK
    if result.status != "complete":
        print(f"reason: {result.reason}", file=sys.stderr)
        code = EXIT_INTERRUPTED if "Ctrl-C" in result.reason else EXIT_ABORTED
    analyses, sign = after_run(result.status, plan.procedure.analyses, limits)
    code = max(code, _analyses(outcome.path, analyses, quiet))
    if sign:
        code = max(code, _report(outcome.path, limits, operator))
    return code


def _analyses(path, names, quiet: bool = False) -> int:
    """The declared analyses of a complete run (:func:`bench.pipeline.analyse`),
    with their progress line, printed."""
    if not names:
        return EXIT_OK  # nor import them (a second)
    from bench.pipeline import analyse
    from bench.progress import Phases

    code = EXIT_OK
    with Phases(enabled=not quiet) as progress:
        outcomes = analyse(path, names, progress)
    for outcome in outcomes:
        if not outcome.ok:
            print(f"bench: {path}: {outcome.refused}", file=sys.stderr)
            code = EXIT_ABORTED
        elif outcome.name == "calibration":
            _print_calibrations(outcome.results)
        else:
            _print_noise(outcome.results)
    return code


def cmd_import(args) -> int:
    from bench.recording_import import ANALYSES, import_recording

    analyses = None
    if args.analyses is not None:
        analyses = tuple(a.strip() for a in args.analyses.split(","))
        unknown = [a for a in analyses if a not in ANALYSES]
        if unknown:
            raise BenchError(f"--analyses {args.analyses!r}: expected a comma-separated list of {', '.join(ANALYSES)}")
    limits = _load_limits(args.limits)
    path, imported = import_recording(args.recording, args.out, args.dut, args.latitude, args.height, args.operator or "",
                                      analyses, __version__, report=lambda text: print(text, file=sys.stderr))
    return _after_import(args.recording, path, imported, limits, args.operator, "imported", db=args.db)


def _after_import(source, path, imported, limits, operator, done: str, quiet: bool = False, db: str | None = None) -> int:
    import yaml

    kinds = [s.kind for s in imported.steps]
    print(f"{source}: {len(imported.time)} samples at {imported.rate_hz:.6g} Hz, {kinds.count('position')} static positions, "
          f"{kinds.count('rate')} rate plateaus" + (", no reference (one static step)" if "wait" in kinds else ""))
    print(f"run {imported.run_id}: {done} -> {path}")
    analyses = yaml.safe_load(imported.description)["analyses"]
    code = max(_analyses(path, analyses, quiet), _report(path, limits, operator))
    _to_database(db, path)
    return code


def _to_database(db: str | None, path) -> None:
    """Index the run at ``path`` into the results database
    (:func:`bench.db.sync.index_run`); what went wrong is a warning."""
    from bench.db.sync import index_run

    for warning in index_run(db, path):
        print(f"warning: {warning}", file=sys.stderr)


def _load_limits(path):
    if path is None:
        return None
    from reports.limits import load_limits

    return load_limits(path)


def _cancelled_before_start(plan, args, limits, reason: str) -> int:
    """The operator cancelled before anything ran: an aborted run file with no
    steps, and with --limits its aborted acceptance record."""
    from bench.runner import record_cancelled

    run_id, path = record_cancelled(plan, args.out, args.operator or "", reason)
    print(f"run {run_id}: aborted before the first step ({reason}) -> {path}", file=sys.stderr)
    if limits is not None:
        _report(path, limits, args.operator)
    _to_database(args.db, path)
    return EXIT_ABORTED


def _report(path, limits, operator) -> int:
    """Sign the run off (:func:`bench.pipeline.sign_off`) and print the outcome,
    once the record is stored."""
    from bench.pipeline import sign_off

    done = sign_off(path, limits, operator)
    if done.record_path is None:
        print(f"bench: FAILED: {done.failure}; no result is valid for this evaluation "
              "(the run file and earlier records are unchanged)", file=sys.stderr)
        return EXIT_ABORTED
    record = done.record
    for d in record.duts:
        c = d.counts()
        print(f"DUT {d.serial}: {d.outcome.upper()}  ({c['pass']} pass, {c['conditional']} conditional, {c['fail']} fail, "
              f"{c['not measured']} not measured; {c['marginal']} marginal)")
        for reason in d.reasons if d.outcome != "pass" else ():
            print(f"  - {reason}")
        for m in d.measurements:
            if m.outcome in ("fail", "conditional") or m.marginal:
                shown = "marginal" if m.outcome == "pass" else m.outcome
                sigma = "" if m.sigma is None else f" ± {m.sigma:.3g}"
                print(f"  {shown:<11} {m.name:<28} {m.value:>12.5g}{sigma} {m.unit:<16} margin {m.margin:.4g}")
    rule = record.decision_rule
    if limits is not None and limits.limits:
        print(f"decision rule: {rule['rule']}" + (f", guard band w = {rule['k']:g} u" if rule["rule"] == "guarded" else "")
              + f"; uncertainties expanded with k = {rule['k']:g} (about {100 * rule['coverage_probability']:.0f} % coverage)")
    low_tur = sorted({m.name for d in record.duts for m in d.measurements if m.tur_low})
    if low_tur:
        print(f"warning: test uncertainty ratio below 4:1 for {len(low_tur)} measurement(s): {', '.join(low_tur[:6])}"
              + (" ..." if len(low_tur) > 6 else ""), file=sys.stderr)
    hint = "" if limits is not None and limits.limits else " (no limits given: use --limits reports/limits/NAME.yaml)"
    print(f"batch {record.outcome.upper()}{hint}: record {done.record_path}")
    if done.report_path is None:
        print(f"bench: {done.failure}", file=sys.stderr)
        return EXIT_ABORTED
    print(f"report {done.report_path}")
    return EXIT_OK if done.accepted else EXIT_ABORTED


def _noise_run(path, out_dir, calibrations, dut: str = "recording", quiet: bool = False) -> int:
    from bench.noise import analyze_noise, analyze_noise_recording
    from bench.progress import Phases

    if path.suffix.lower() == ".csv" and calibrations:
        raise BenchError(f"{path}: --calibration applies to run files; a recording's noise is that of its outputs")
    with Phases(enabled=not quiet) as progress:
        if path.suffix.lower() == ".csv":
            results = [analyze_noise_recording(path, out_dir, dut, progress=progress)]
        else:
            results = analyze_noise(path, out_dir, calibrations, progress=progress)
    _print_noise(results)
    return EXIT_OK


def _print_noise(results) -> None:
    from reports.noise_summary import format_noise_summary

    for r in results:
        doc = json.loads(r.path.read_text())
        print(format_noise_summary(f"noise of {r.imu} (DUT {r.serial}), {r.duration_s:.0f} s at {r.rate_hz:g} Hz -> {r.path}",
                                   doc["channels"], r.duration_s))


def cmd_noise(args) -> int:
    calibrations = {}
    for item in args.calibration or []:
        imu, _, file = item.rpartition("=")
        calibrations[imu or "imu1"] = file
    code = _noise_run(Path(args.run), args.out, calibrations, args.dut, args.quiet)
    if Path(args.run).suffix.lower() != ".csv":
        _to_database(args.db, args.run)
    return code


def cmd_report(args) -> int:
    code = _report(Path(args.run), _load_limits(args.limits), args.operator)
    _to_database(args.db, args.run)
    return code


def _calibrate_run(path, out_dir, full_g: bool, quiet: bool = False) -> int:
    from bench.analyze import analyze_run

    return _report_calibrations(path, lambda progress: analyze_run(path, out_dir, full_g=full_g, progress=progress), quiet)


def _report_calibrations(path, analyse, quiet: bool = False) -> int:
    """``analyse(progress)``: the calibrations, its phases shown by ``progress``
    (:class:`bench.progress.Phases`), closed before anything is printed."""
    from analysis.deterministic import NotEnoughData
    from bench.progress import Phases

    try:
        with Phases(enabled=not quiet) as progress:
            results = analyse(progress)
    except NotEnoughData as exc:
        print(f"bench: {path}: cannot calibrate: {exc}", file=sys.stderr)
        return EXIT_ABORTED
    _print_calibrations(results)
    return EXIT_OK


def _print_calibrations(results) -> None:
    from reports.calibration_summary import format_summary

    for r in results:
        print(format_summary(f"calibration of {r.imu} (DUT {r.serial}) -> {r.path}", r.calibration, r.residuals, r.document))
        print(f"  C header -> {r.header}")


def cmd_analyze(args) -> int:
    path = Path(args.input)
    if args.sections is not None:  # a table-less session (docs/tableless.md)
        from bench.tableless_session import analyze_session

        if path.suffix.lower() != ".csv":
            raise BenchError(f"{path}: --sections goes with a session's recording CSV")
        if args.rate is None:
            raise BenchError("--rate HZ: the session's sample rate is needed (its CSV has no time column)")
        return _report_calibrations(path, lambda progress: [analyze_session(
            path, args.sections, args.rate, args.dut, args.out, args.gyro_unit, args.accel_unit, args.gravity, args.latitude,
            args.height, args.noise, report=lambda text: print(text, file=sys.stderr if text.startswith("warning") else sys.stdout),
            progress=progress)], args.quiet)
    if path.suffix.lower() == ".csv":
        from bench.recording import analyze_recording

        def report(text: str) -> None:
            print(text, file=sys.stderr if text.startswith("warning") else sys.stdout)

        return _report_calibrations(path, lambda progress: [analyze_recording(
            path, args.out, latitude_deg=args.latitude, height_m=args.height, full_g=args.full_g, dut=args.dut, report=report,
            progress=progress)], args.quiet)
    code = _calibrate_run(path, args.out, args.full_g, args.quiet)
    _to_database(args.db, path)
    return code


def cmd_convert(args) -> int:
    from bench import __version__
    from common.files import create_new, json_text
    from reports.calibration_file import FORMAT
    from reports.imucal_file import from_imucal, read_json, to_imucal

    doc = read_json(args.input)
    if not isinstance(doc, dict):
        raise BenchError(f"{args.input}: not a calibration (a JSON object)")
    if doc.get("format") == FORMAT:
        out, what = to_imucal(doc), "imucal's Ferraris calibration JSON"
    elif "cal_type" in doc:
        out, what = from_imucal(doc, args.dut, __version__), "calibration.json"
    else:
        raise BenchError(f"{args.input}: neither a calibration.json ({FORMAT}) nor an imucal calibration (cal_type)")
    create_new(args.output, json_text(out).encode("utf-8"))
    print(f"{args.input} -> {args.output} ({what})")
    return EXIT_OK


def cmd_export(args) -> int:
    from bench.analyze import run_recording
    from bench.progress import Phases
    from bench.recording import write_recording

    from common.files import open_atomic
    from bench.runstore import require_intact

    target = Path(args.csv)
    if target.exists() and (target.resolve() == Path(args.run).resolve() or _is_hdf5(target)):
        raise BenchError(f"{target}: is an HDF5 file (a run?); bench export never writes over one")
    if target.is_file() and not args.force:
        raise BenchError(f"{target}: exists; bench export does not replace a file (it may be the recording a run "
                         "was imported from): give another name, or --force to replace it")
    with Phases(enabled=not args.quiet) as progress:
        progress.phase("checking the run file")
        require_intact(args.run, "exported")
        imu, columns = run_recording(args.run, args.imu, progress=progress)
        with open_atomic(args.csv) as f:
            write_recording(f, *columns, progress=progress)
    print(f"{imu}: {len(columns[0])} samples -> {args.csv}")
    return EXIT_OK


def _is_hdf5(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(8) == b"\x89HDF\r\n\x1a\n"
    except OSError:
        return False


def cmd_runs(args) -> int:
    from bench.runstore import read_run_info

    folder = Path(args.dir)
    if folder.exists() and not folder.is_dir():
        raise BenchError(f"{folder}: is a file, not a folder of runs")
    files = sorted(folder.glob("*.h5")) if folder.is_dir() else []
    # what a process killed while creating a run file leaves: never a run, safe to delete, but not to hide
    strays = sorted(folder.glob(".*.h5.partial")) if folder.is_dir() else []
    for stray in strays:
        print(f"note: {stray}: left by a process that ended while creating a run file "
              f"({stray.stat().st_size / 1e6:.1f} MB, holds no run; safe to delete)", file=sys.stderr)
    if not files:
        print(f"no run files in {folder}")
        return EXIT_OK
    rows = [("run id", "status", "mode", "steps", "started (UTC)", "outcome", "DUTs", "procedure", "file")]
    for f in files:
        try:
            info = read_run_info(f)
            a = info.attrs
            duts = ",".join(json.loads(a["dut_serials"]).values())
            rows.append((str(a["run_id"]), info.shown_status, str(a["mode"]), f"{a['steps_completed']}/{a['steps_planned']}",
                         str(a["started_utc"]) or "-", _current_outcome(f), duts, str(a["procedure_name"]), str(f)))
        except Exception as exc:  # one bad file is listed as such; it never hides the others
            rows.append(("?", "unreadable", "", "", "", "", "", "", f"{f} ({exc})"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)) + "  " + r[-1])
    return EXIT_OK


def _current_outcome(run_path: Path) -> str:
    """The outcome of the run's current (newest) acceptance record, '-' if it has none."""
    from bench.records import list_records

    valid = [r for r in list_records(run_path) if not r.problem]
    return valid[-1].outcome.upper() if valid else "-"


def cmd_show(args) -> int:
    from bench.runstore import is_being_written, read_analysis, read_run_info
    from bench.records import list_records

    info = read_run_info(args.run)
    a = info.attrs
    live = is_being_written(args.run)
    status = "running (being written now)" if live else info.shown_status
    print(f"run        {a['run_id']}  ({info.path})")
    print(f"status     {status}" + (f": {a['abort_reason']}" if a.get("abort_reason") else ""))
    print(f"mode       {a['mode']}   software {a['software_version']}   seed {a['seed']}")
    print(f"procedure  {a['procedure_name']}  {a['procedure_path']}  sha256 {str(a['procedure_sha256'])[:16]}...")
    print(f"station    {a['station_name']}  {a['station_path']}  sha256 {str(a['station_sha256'])[:16]}...")
    print(f"operator   {a['operator'] or '-'}")
    print(f"times      created {a['created_utc']}  started {a['started_utc']}  ended {a['ended_utc'] or '-'}")
    if "import_source_sha256" in a:
        print(f"source     {a['import_source_path']}  sha256 {str(a['import_source_sha256'])[:16]}... (no table: an imported recording)")
    else:
        print(f"table      stopped at the end: {a.get('table_stopped', '?')}")
    for name, imu in info.imus.items():
        total = sum(s.samples.get(name, 0) for s in info.steps)
        print(f"imu        {name}: serial {imu.get('serial', '?')}, {imu.get('backend', '?')}, {imu.get('sample_rate_hz', math.nan):.6g} Hz, "
              f"{total} samples")
        link = {k[5:].replace("_", " "): v for k, v in imu.items() if k.startswith("link_")}
        if link:
            print("           link: " + ", ".join(f"{k} {v}" for k, v in link.items()))
    kinds: dict[str, int] = {}
    for s in info.steps:
        kinds[s.kind] = kinds.get(s.kind, 0) + 1
    print(f"steps      {len(info.steps)} stored of {a['steps_planned']} planned ("
          + ", ".join(f"{n} {k}" for k, n in kinds.items()) + ")")
    done = [] if live else [f"{name} ({', '.join(found)})" for name in ("calibration", "noise") if (found := read_analysis(args.run, name))]
    print(f"analyses   {', '.join(done) if done else '-'}")
    records = list_records(args.run)
    if records:
        print(f"records    {len(records)} acceptance record(s), newest last (the current one):")
        for r in records:
            if r.problem:
                print(f"             {r.path.name}: {r.problem}")
            else:
                print(f"             {r.record_id}  {r.outcome.upper():<13}  limits {r.limits_name}, {r.rule}  ({r.path})")
    else:
        print("records    - (bench report RUN.h5 --limits FILE makes one)")
    ends = [s.t_end for s in info.steps if not math.isnan(s.t_end)]
    if ends:
        print(f"duration   {_duration(max(ends))} of run time")
    if args.steps:
        for s in info.steps:
            rec = 0.0 if math.isnan(s.record_start) else s.record_end - s.record_start
            print(f"  {s.index:>4} {s.kind:<11} {s.status:<10} {s.name[:36]:<36} t {s.t_start:9.2f}-{s.t_end:9.2f} s  "
                  f"record {rec:7.2f} s  samples {sum(s.samples.values())}")
    return EXIT_OK


def cmd_verify(args) -> int:
    from bench.records import verify

    checks = verify(args.record)
    for c in checks:
        print(f"{'ok' if c.ok else 'FAILED':<7} {c.what:<12} {c.detail}")
    bad = [c for c in checks if not c.ok]
    print(f"{args.record}: " + ("verified: the record and everything it relied on are unchanged" if not bad else
                                 f"NOT verified: {len(bad)} check(s) failed"))
    return EXIT_OK if not bad else EXIT_ABORTED


DEFAULT_LINK_DIR = "the user's own: $XDG_RUNTIME_DIR/imu-bench, else /tmp/imu-bench-UID"  # drivers.sim.instance.user_folder


def cmd_serve(args) -> int:
    from station_app.server import serve

    return serve(args.station, args.approved, args.out, args.db, args.host, args.port, args.speed,
                 users=args.users, tls=(args.tls_cert, args.tls_key), no_tls=args.no_tls)


def _new_password(name: str) -> str:
    """A password typed twice at a terminal, or one line of standard input (scripts, provisioning)."""
    import getpass

    if not sys.stdin.isatty():
        return sys.stdin.readline().rstrip("\r\n")
    first = getpass.getpass(f"password for {name}: ")
    if getpass.getpass("the same again: ") != first:
        raise BenchError("the two passwords differ; nothing was changed")
    return first


def cmd_users(args) -> int:
    from station_app.users import change_users, check_name, load_users

    if args.action == "list":
        if args.name is not None or args.role is not None:
            raise BenchError("bench users FILE list takes no user name or role")
        users = load_users(args.file).users.values()
        for u in users:
            print(f"{u.name:<32}  {u.role:<8}  password set {u.changed_utc or 'unknown'}")
        if not users:
            print(f"{args.file}: no users")
        return EXIT_OK
    if args.name is None:
        raise BenchError(f"bench users FILE {args.action} NAME: give the user's name")
    check_name(args.name)
    if args.action == "add":
        if args.role is None:
            raise BenchError("bench users FILE add NAME --role operator|engineer: give the user's role")
        done = change_users(args.file, args.name, args.role, _new_password(args.name), new=True)
    elif args.action == "password":
        done = change_users(args.file, args.name, password=_new_password(args.name))
    elif args.action == "role":
        if args.role is None:
            raise BenchError("bench users FILE role NAME --role operator|engineer: give the new role")
        done = change_users(args.file, args.name, args.role)
    else:
        done = change_users(args.file, args.name, remove=True)
    print(f"{args.file}: {done}")
    return EXIT_OK


def cmd_simulate(args) -> int:
    import signal
    import threading

    from bench.faults import parse_faults
    from bench.station import load_station
    from bench.virtual_bench import VirtualBench, VirtualBenchOptions
    from drivers.sim.instance import user_folder

    config = load_station(args.station)
    if not config.simulated:
        raise BenchError(f"{config.path}: bench simulate serves a simulated station (simulated table and IMUs)")
    faults = parse_faults(args.fault or [], config)
    try:
        datagram = int(args.datagram, 0)
    except ValueError:
        raise BenchError(f"--datagram {args.datagram!r}: expected an identifier such as 0x93") from None
    link_dir = Path(args.link_dir) if args.link_dir else user_folder()
    options = VirtualBenchOptions(port=args.port, rtu=args.rtu, datagram=datagram, link_dir=str(link_dir),
                                  seed=args.seed, word_order=args.word_order)
    stop = threading.Event()
    # the links are removed on the way out: Ctrl-C, kill (TERM) and a closed terminal (HUP) all end here
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    bench = VirtualBench(config, options)
    try:
        bench.start()
        print(f"virtual bench {config.name}: Modbus TCP 127.0.0.1:{bench.tcp_port} (unit {options.unit})")
        for name, path in bench.device_paths().items():
            what = "Modbus RTU" if name == "table-rtu" else f"STIM300 0x{datagram:02X}"
            print(f"  {name}: {what} on {path} (link {link_dir / name})")
        if bench.chamber_port is not None:
            print(f"  chamber: Watlow F4T (Data Map 1) on Modbus TCP 127.0.0.1:{bench.chamber_port} (unit 1)")
        text = bench.station_text("rtu" if args.rtu and args.station_transport == "rtu" else "tcp")
        if args.write_station:
            from common.files import write_text_atomic

            write_text_atomic(Path(args.write_station), text)
            print(f"station file: {args.write_station}")
        elif bench.is_users_own and args.station is None and (datagram, args.word_order, args.station_transport) == (0x93, "big", "tcp"):
            print("station file: stations/virtual-bench.yaml (its `virtual-bench` port and devices find this bench), e.g.\n"
                  "  bench run procedures/quick-calibration.yaml --station stations/virtual-bench.yaml")
        else:
            print("station file (save it and pass it to bench run --station):\n" + text)
        print("ready; Ctrl-C stops the virtual bench", flush=True)
        start = bench.clock.now()
        for at_s, kind, target, probability in faults:
            if stop.wait(max(0.0, at_s - (bench.clock.now() - start))):
                break
            bench.inject(kind, target, probability)
            print(f"t = {bench.clock.now() - start:.1f} s: injected {kind} {target} {probability if kind in ('corrupt', 'drop') else ''}".rstrip(),
                  flush=True)
        stop.wait(None if args.duration is None else max(0.0, args.duration - (bench.clock.now() - start)))
    finally:
        bench.close()
        for name, emitter in bench.emitters.items():
            print(f"{name}: " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in emitter.counts.items()), flush=True)
        for s, handler in previous.items():
            signal.signal(s, handler)
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    from bench.cli_results import db_option

    p = argparse.ArgumentParser(prog="bench", description="Rate-table test bench for IMU calibration and acceptance.")
    p.add_argument("--version", action="version", version=f"bench {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = p.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a procedure on the station (the built-in simulated bench by default)")
    run.add_argument("procedure", nargs="?", help="procedure YAML file (with --resume: default the run's own)")
    run.add_argument("--resume", metavar="RUN.h5", help="continue an aborted or interrupted run in its file, "
                     "after checking procedure, station and DUT serials are the run's")
    run.add_argument("--station", help="station YAML file (default: the built-in simulated station)")
    run.add_argument("--out", default="runs", help="folder for the run file (default: ./runs)")
    run.add_argument("--seed", type=int, help="seed of the simulated devices (default: random, stored in the run)")
    run.add_argument("--operator", help="operator name stored with the run")
    run.add_argument("--dut", action="append", help="DUT serial number, once per IMU in station order")
    run.add_argument("--yes", action="store_true", help="answer prompts automatically on hardware")
    run.add_argument("--limits", help="acceptance limits file: a sealed acceptance record and certificate (docs/acceptance.md)")
    run.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    db_option(run)
    run.set_defaults(func=cmd_run)

    plan = sub.add_parser("plan", help="show the expanded steps, duration and limit violations; moves nothing")
    plan.add_argument("procedure")
    plan.add_argument("--station", help="station YAML file (default: the built-in simulated station)")
    plan.add_argument("--noise", metavar="NOISE_JSON",
                      help="the IMU's noise from a noise analysis (noise.json of a static run; default: the station's "
                           "description of its simulated unit)")
    plan.add_argument("--limits", metavar="LIMITS", help="limits file: test uncertainty ratios and sigma limits per parameter")
    plan.set_defaults(func=cmd_plan)

    design = sub.add_parser("design", help="tune a calibration's dwell times and family sizes to meet limits in the least time")
    design.add_argument("procedure")
    design.add_argument("--limits", required=True, metavar="LIMITS", help="the limits every parameter must meet")
    design.add_argument("--target-tur", type=float, default=4.0, metavar="TUR",
                        help="test uncertainty ratio asked of limits on values (default 4, i.e. 4:1)")
    design.add_argument("--out", metavar="FILE", help="write the tuned procedure here (never over a file)")
    design.add_argument("--station", help="station YAML file (default: the built-in simulated station)")
    design.add_argument("--noise", metavar="NOISE_JSON", help="the IMU's noise from a noise analysis (as for bench plan)")
    design.set_defaults(func=cmd_design)

    analyze = sub.add_parser("analyze", help="calibrate the IMUs of a run file or of a recording CSV")
    analyze.add_argument("input", help="RUN.h5, or RECORDING.csv (see docs/csv-import.md)")
    analyze.add_argument("--out", help="folder for SERIAL/calibration.json and calibration.h (default: beside the input, named after it)")
    analyze.add_argument("--full-g", action="store_true", help="fit the full 3x3 gyro g-sensitivity instead of its diagonal")
    analyze.add_argument("--format", choices=("json", "c-header"), default="json",
                         help="accepted for compatibility, no longer needed: calibration.h is always written with calibration.json")
    analyze.add_argument("--latitude", type=float, help="CSV only: site latitude, deg (checks the reference's gravity)")
    analyze.add_argument("--height", type=float, default=0.0, help="CSV only: site height, m")
    analyze.add_argument("--dut", default="recording", help="CSV only: the DUT serial (default: 'recording')")
    analyze.add_argument("--sections", help="a table-less session's section list (YAML or imucal's JSON; docs/tableless.md)")
    analyze.add_argument("--rate", type=float, help="with --sections: the samples' rate, Hz")
    analyze.add_argument("--gyro-unit", default="deg/s", help="with --sections: the CSV's gyro unit (default deg/s)")
    analyze.add_argument("--accel-unit", default="m/s^2", help="with --sections: the CSV's accelerometer unit (default m/s^2)")
    analyze.add_argument("--gravity", type=float, help="with --sections: local gravity, m/s^2 (or --latitude and --height)")
    analyze.add_argument("--noise", help="with --sections: the unit's noise.json (bench noise of a static recording)")
    analyze.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    db_option(analyze)
    analyze.set_defaults(func=cmd_analyze)

    imp = sub.add_parser("import", help="store a recording CSV as a run file, then analyse and report it (docs/csv-import.md)")
    imp.add_argument("recording", help="RECORDING.csv (docs/csv-import.md; its ref_* columns may be left out)")
    imp.add_argument("--out", default="runs", help="folder for the run file (default: ./runs)")
    imp.add_argument("--dut", default="recording", help="the DUT serial (default: 'recording')")
    imp.add_argument("--latitude", type=float, help="site latitude, deg (stored; checks the reference's gravity)")
    imp.add_argument("--height", type=float, default=0.0, help="site height, m")
    imp.add_argument("--analyses", help="analyses the run declares, comma-separated: calibration, noise "
                     "(default: calibration with a reference, noise without)")
    imp.add_argument("--operator", help="operator name stored with the run")
    imp.add_argument("--limits", help="acceptance limits file: a sealed acceptance record and certificate (docs/acceptance.md)")
    db_option(imp)
    imp.set_defaults(func=cmd_import)

    report = sub.add_parser("report", help="a new acceptance record and certificate of a run (earlier records are kept)")
    report.add_argument("run")
    report.add_argument("--limits", help="acceptance limits file (reports/limits/*.yaml)")
    report.add_argument("--operator", help="operator signing off (default: the run's)")
    db_option(report)
    report.set_defaults(func=cmd_report)

    noise = sub.add_parser("noise", help="Allan deviation, noise terms and Kalman bias tracking of a static run or recording")
    noise.add_argument("run", help="RUN.h5, or RECORDING.csv (docs/csv-import.md; its ref_* columns may be left out)")
    noise.add_argument("--dut", default="recording", help="CSV only: the DUT serial (default: 'recording')")
    noise.add_argument("--out", help="folder for SERIAL/noise.json (default: beside the run, named after it)")
    noise.add_argument("--calibration", action="append", metavar="[IMU=]FILE",
                       help="calibration.json to compensate an IMU's outputs before tracking (default IMU: imu1)")
    noise.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    db_option(noise)
    noise.set_defaults(func=cmd_noise)

    convert = sub.add_parser("convert", help="a calibration.json as imucal's calibration JSON, or back (docs/tableless.md)")
    convert.add_argument("input", help="calibration.json, or an imucal calibration JSON")
    convert.add_argument("output", help="the file to write (never replaced)")
    convert.add_argument("--dut", default="imucal", help="from imucal: the DUT serial to name (default: 'imucal')")
    convert.set_defaults(func=cmd_convert)

    export = sub.add_parser("export", help="write one IMU of a run as a recording CSV (docs/csv-import.md)")
    export.add_argument("run")
    export.add_argument("csv")
    export.add_argument("--imu", help="IMU name (default: the first)")
    export.add_argument("--force", action="store_true", help="replace OUT.csv if it exists (never an HDF5 file)")
    export.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    export.set_defaults(func=cmd_export)

    runs = sub.add_parser("runs", help="list stored runs with their status")
    runs.add_argument("dir", nargs="?", default="runs")
    runs.set_defaults(func=cmd_runs)

    replay = sub.add_parser("replay", help="re-run a stored run through the sequencer from its recorded data (a new run file)")
    replay.add_argument("run", help="the run file to replay")
    replay.add_argument("--procedure", help="a changed procedure to replay it through (same motions; default: the run's own)")
    replay.add_argument("--out", help="folder for the replayed run (default: beside the source)")
    replay.add_argument("--limits", help="acceptance limits file for the replayed run's report")
    replay.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    db_option(replay)
    replay.set_defaults(func=cmd_replay)

    from bench.cli_results import add_commands

    add_commands(sub)

    sim = sub.add_parser("simulate", help="serve the simulated bench over Modbus and STIM300 ptys for bench run --station")
    sim.add_argument("--station", help="simulated station to serve (default: the built-in one)")
    sim.add_argument("--port", type=int, default=0, help="Modbus TCP port on 127.0.0.1 (default 0: a free one)")
    sim.add_argument("--rtu", action="store_true", help="also serve Modbus RTU on a pty")
    sim.add_argument("--station-transport", choices=("tcp", "rtu"), default="tcp", help="which Modbus the station file uses")
    sim.add_argument("--datagram", default="0x93", help="STIM300 datagram identifier the IMUs send (default 0x93)")
    sim.add_argument("--word-order", choices=("big", "little"), default="big", help="float32 register word order")
    sim.add_argument("--seed", type=int, default=0, help="seed of the simulated IMUs' noise (default 0)")
    sim.add_argument("--link-dir", help=f"folder for the pty links (default {DEFAULT_LINK_DIR}, which "
                     "stations/virtual-bench.yaml finds; any other: use --write-station)")
    sim.add_argument("--write-station", metavar="FILE", help="write the station file for this bench to FILE")
    sim.add_argument("--fault", action="append", metavar="SPEC",
                     help="inject a fault: KIND[:TARGET[:PROBABILITY]][@SECONDS], kinds " + ", ".join(FAULT_KINDS))
    sim.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    sim.set_defaults(func=cmd_simulate)

    serve = sub.add_parser("serve", help="the operator station: run approved tests from a browser, live")
    serve.add_argument("--station", help="station file (default: the built-in simulated one)")
    serve.add_argument("--approved", required=True, metavar="FILE",
                       help="the tests an operator may start here: procedure and limits pairs (docs/station-app.md)")
    serve.add_argument("--out", default="runs", help="folder for the runs (default runs)")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8000, help="port (default 8000; 0: a free one, printed)")
    serve.add_argument("--speed", type=float, default=1.0,
                       help="a simulated station runs this many times faster than real time (default 1)")
    serve.add_argument("--users", metavar="FILE",
                       help="users file (bench users): everyone logs in; needed to serve beyond 127.0.0.1")
    serve.add_argument("--tls-cert", metavar="PEM", help="certificate chain for HTTPS (with --tls-key)")
    serve.add_argument("--tls-key", metavar="PEM", help="the certificate's private key")
    serve.add_argument("--no-tls", action="store_true",
                       help="serve beyond 127.0.0.1 over plain HTTP (only behind a proxy that adds TLS)")
    db_option(serve)
    serve.set_defaults(func=cmd_serve)

    users = sub.add_parser("users", help="the station app's users: names, roles, passwords (argon2id hashes)")
    users.add_argument("file", help="the users file (created by the first add)")
    users.add_argument("action", choices=("add", "password", "role", "remove", "list"))
    users.add_argument("name", nargs="?", help="the user's name")
    users.add_argument("--role", choices=("operator", "engineer"),
                       help="operator: start approved tests; engineer: also approve tests")
    users.set_defaults(func=cmd_users)

    verify = sub.add_parser("verify", help="check an acceptance record's seal and the files it relied on")
    verify.add_argument("record", help="RUN/records/RECORD_ID.json (or RUN/report.json, the current record)")
    verify.set_defaults(func=cmd_verify)

    show = sub.add_parser("show", help="summarise one stored run")
    show.add_argument("run")
    show.add_argument("--steps", action="store_true", help="list every step")
    show.set_defaults(func=cmd_show)
    return p


EXIT_INTERNAL = 3


def main(argv: list[str] | None = None, post_run_helper: bool = False) -> int:
    """The CLI. ``post_run_helper``: a run's analyses and report are done by
    a process forked before it (:mod:`bench.postrun`), as the ``bench``
    command does; called in-process (tests, scripts), all is done here."""
    args = build_parser().parse_args(argv)
    args.post_run_helper = post_run_helper
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s",
                        stream=sys.stderr)

    def command() -> int:
        _check_names(args)
        return args.func(args)

    return _handled(command, args.debug)


def _handled(call, debug: bool) -> int:
    """``call()``'s exit code, every failure a message and an exit code, not a traceback."""
    try:
        return call()
    except BenchError as exc:
        if debug:
            traceback.print_exc()
        print(f"bench: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("bench: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into a pager or head that closed early
        sys.stderr.close()
        return EXIT_OK
    except OSError as exc:  # the environment: a folder that is a file, no permission, a full disk
        if debug:
            traceback.print_exc()
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"bench: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # a bug: say so plainly; the traceback only on request
        if debug:
            traceback.print_exc()
        print(f"bench: internal error: {type(exc).__name__}: {exc} (run again with --debug for the traceback, "
              "and please report it)", file=sys.stderr)
        return EXIT_INTERNAL


def entry() -> None:
    """The `bench` command: `main`, then an exit that skips the interpreter's teardown.

    Tearing down numpy, scipy, h5py and matplotlib module by module after a
    finished command took 0.27-0.6 s of a 3-5 s simulated calibration (measured
    2026-12-21, docs/simulation.md#speed) and does nothing a user needs: every
    file a command writes is closed by the command itself (runstore, records
    and reports use context managers), the worker threads are daemons, and
    the output streams and log handlers are flushed here. Under a profiler,
    a tracer or coverage the exit is the ordinary one, so they write their data.
    """
    code = main(post_run_helper=True)
    if sys.gettrace() or sys.getprofile() or "coverage" in sys.modules:
        sys.exit(code)  # a profiler or coverage writes its data at exit: let it
    exit_now(code)


def _check_names(args) -> None:
    """Names given on the command line are checked before anything is read or moves."""
    if getattr(args, "operator", None) is not None:
        check_label(args.operator, "--operator")
    dut = getattr(args, "dut", None)
    for serial in [dut] if isinstance(dut, str) else dut or []:
        check_serial(serial, "--dut")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
