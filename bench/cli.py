"""The ``bench`` command line: run, plan, analyze, noise, report, export, runs, show, replay, simulate."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path

from bench import __version__
from bench.errors import BenchError, PlanRefused
from bench.plan import Plan, compile_plan
from bench.procedure import load_procedure
from bench.station import load_station

log = logging.getLogger("bench")

EXIT_OK, EXIT_ABORTED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _compile(args) -> Plan:
    station = load_station(args.station)
    return compile_plan(load_procedure(args.procedure), station)


def _describe_step(step, axis_names) -> str:
    if step.kind == "position":
        angles = ", ".join(f"{n} {math.degrees(a):8.3f}" for n, a in zip(axis_names, step.targets))
        return f"angles [{angles}] deg"
    if step.kind == "rate":
        text = f"{step.rate_axis} at {math.degrees(step.rate):8.3f} deg/s, ramp {math.degrees(step.acceleration):g} deg/s^2"
        return text + (f", {step.revolutions} rev" if step.revolutions else "")
    if step.kind == "wait":
        return "hold"
    return f"prompt: {step.message}" + (" (fixture change)" if step.fixture else "")


def cmd_plan(args) -> int:
    plan = _compile(args)
    names = plan.station.table.axis_names
    print(f"procedure {plan.procedure.name} ({plan.procedure.path}) on station {plan.station.name} ({plan.station.path})")
    print(f"{'#':>4}  {'start':>9}  {'length':>8}  {'record':>8}  {'kind':<8}  {'name':<28}  command")
    for s in plan.steps:
        print(f"{s.index:>4}  {_duration(s.estimated_start):>9}  {s.estimated_duration:7.1f}s  {s.record:7.1f}s  {s.kind:<8}  "
              f"{s.name[:28]:<28}  {_describe_step(s, names)}")
    print(f"{len(plan.steps)} steps, estimated duration {_duration(plan.estimated_duration)} "
          f"({plan.estimated_duration:.0f} s)")
    if plan.violations:
        print(f"\n{len(plan.violations)} limit violation(s); this procedure will not run on this station:")
        for v in plan.violations:
            print(f"  {v}")
        return EXIT_USAGE
    print("no limit violations")
    return EXIT_OK


def resolve_serials(config, duts: list[str] | None, ask=None) -> list[str]:
    """DUT serials, one per IMU: from ``--dut``, else asked for with ``ask(imu,
    default)`` (a terminal on hardware), else the station's. Duplicates are refused."""
    if duts:
        if len(duts) != len(config.imus):
            raise BenchError(f"--dut was given {len(duts)} time(s); station {config.name} has {len(config.imus)} IMU(s)")
        serials = list(duts)
    elif ask is not None:
        serials = [ask(imu.name, imu.serial) for imu in config.imus]
    else:
        serials = [imu.serial for imu in config.imus]
    seen = {}
    for imu, serial in zip(config.imus, serials):
        if not serial.strip():
            raise BenchError(f"IMU {imu.name} has no serial number")
        if serial in seen:
            raise BenchError(f"serial {serial!r} is given to both {seen[serial]} and {imu.name}; every DUT of a batch needs its own")
        seen[serial] = imu.name
    return serials


def _ask_serial(imu: str, default: str) -> str:
    from bench.operator import OperatorCancelled

    sys.stderr.write(f"DUT serial for {imu} [{default}] (q to cancel): ")
    sys.stderr.flush()
    answer = sys.stdin.readline()
    if answer == "" or answer.strip().lower() == "q":
        raise OperatorCancelled(f"the operator cancelled at the serial prompt for {imu}")
    return answer.strip() or default


def cmd_run(args) -> int:
    from dataclasses import replace

    from bench.operator import AutoOperator, OperatorCancelled, TerminalOperator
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
    config = plan.station
    interactive = not config.simulated and sys.stdin.isatty()
    try:
        serials = resolve_serials(config, args.dut, _ask_serial if interactive and not args.dut else None)
    except OperatorCancelled as exc:
        return _cancelled_before_start(plan, args, limits, str(exc))
    config = replace(config, imus=tuple(replace(imu, serial=s) for imu, s in zip(config.imus, serials)))
    plan = replace(plan, station=config)
    has_prompts = any(s.kind == "prompt" for s in plan.steps)
    if not config.simulated and has_prompts and not args.yes and not sys.stdin.isatty():
        raise BenchError("the procedure has prompts but there is no terminal to answer them; use --yes to answer them automatically")
    operator = AutoOperator() if config.simulated or args.yes else TerminalOperator()
    progress = Progress(len(plan.steps), plan.estimated_duration, enabled=not args.quiet)
    outcome = run_plan(plan, args.out, operator, seed=args.seed, operator_name=args.operator or "", progress=progress)
    return _after_run(plan, outcome, limits, args.operator)


def _resume(args) -> int:
    from bench.operator import AutoOperator, TerminalOperator
    from bench.progress import Progress
    from bench.resume import resume_point
    from bench.runner import run_plan

    point = resume_point(args.resume, args.procedure, args.station, args.dut)
    plan = point.plan
    limits = _load_limits(args.limits)
    simulated = plan.station.simulated
    operator = AutoOperator() if simulated or args.yes else TerminalOperator()
    print(f"resuming run {point.run_id} at step {point.first_step} of {len(plan.steps)}"
          + (" (re-simulating the stored steps first)" if simulated else ""), file=sys.stderr)
    progress = Progress(len(plan.steps), plan.estimated_duration, enabled=not args.quiet)
    outcome = run_plan(plan, None, operator, operator_name=args.operator or "", progress=progress, resume=point)
    return _after_run(plan, outcome, limits, args.operator)


def cmd_replay(args) -> int:
    from bench.operator import AutoOperator
    from bench.progress import Progress
    from bench.replay import prepare_replay
    from bench.runner import run_plan

    limits = _load_limits(args.limits)
    plan, station = prepare_replay(args.run, args.procedure)
    if not plan.ok:
        raise PlanRefused(list(plan.violations))
    src = station.source
    out = args.out or str(Path(args.run).parent)
    progress = Progress(len(plan.steps), plan.estimated_duration, enabled=not args.quiet)
    outcome = run_plan(plan, out, AutoOperator(), seed=src.seed, station=station, progress=progress, mode="replay",
                       attrs={"replay_source_run_id": src.run_id, "replay_source_sha256": src.sha256,
                              "replay_source_path": str(src.path)})
    return _after_run(plan, outcome, limits, None)


def _after_run(plan, outcome, limits, operator: str | None) -> int:
    """Print the outcome; on a complete run, the procedure's analyses and the report."""
    result = outcome.result
    print(f"run {outcome.run_id}: {result.status}, {result.steps_completed}/{len(plan.steps)} steps -> {outcome.path}")
    code = EXIT_OK
    if result.status != "complete":
        print(f"reason: {result.reason}", file=sys.stderr)
        code = EXIT_INTERRUPTED if "Ctrl-C" in result.reason else EXIT_ABORTED
    else:
        if "calibration" in plan.procedure.analyses:
            code = max(code, _calibrate_run(outcome.path, None, full_g=False))
        if "noise" in plan.procedure.analyses:
            code = max(code, _noise_run(outcome.path, None, {}))
    if limits is not None or (result.status == "complete" and plan.procedure.analyses):
        code = max(code, _report(outcome.path, limits, operator))
    return code


def _load_limits(path):
    if path is None:
        return None
    from reports.limits import load_limits

    return load_limits(path)


def _cancelled_before_start(plan, args, limits, reason: str) -> int:
    """The operator cancelled before anything ran: an aborted run file with no
    steps, and with --limits its aborted acceptance record."""
    from bench.runstore import RunMeta, RunWriter, new_run_id

    run_id = new_run_id()
    path = Path(args.out) / f"{run_id}.h5"
    writer = RunWriter(path, plan, RunMeta(run_id, "hardware", __version__, args.operator or ""))
    writer.finish("aborted", reason)
    print(f"run {run_id}: aborted before the first step ({reason}) -> {path}", file=sys.stderr)
    if limits is not None:
        _report(path, limits, args.operator)
    return EXIT_ABORTED


def _report(path, limits, operator) -> int:
    """Write report.json (atomically, first) and report.html; print the outcome
    only once the record is stored. A record that cannot be stored fails the run."""
    from bench.runstore import mark_failed
    from reports.acceptance import evaluate, write_record
    from reports.html_report import write_report
    from reports.limits import Limits

    path = Path(path)
    limits = limits or Limits("(none)", "", "", "", ())
    record = evaluate(path, limits, operator)
    out_dir = path.with_suffix("")
    try:
        stored = write_record(record, out_dir / "report.json")
    except OSError as exc:
        reason = f"the acceptance record could not be written: {exc}"
        try:
            mark_failed(path, reason)
        except OSError:
            pass
        print(f"bench: FAILED: {reason}; no result is valid for this run", file=sys.stderr)
        return EXIT_ABORTED
    html = write_report(path, record, out_dir)
    for d in record.duts:
        counts = {o: sum(m.outcome == o for m in d.measurements) for o in ("pass", "marginal", "fail", "not measured")}
        print(f"DUT {d.serial}: {d.outcome.upper()}  ({', '.join(f'{n} {o}' for o, n in counts.items())})")
        for m in d.measurements:
            if m.outcome in ("fail", "marginal"):
                margin = "-" if m.margin is None else f"{m.margin:.4g}"
                value = "not measured" if m.value is None else f"{m.value:.5g}"
                print(f"  {m.outcome:<9} {m.name:<28} {value:>12} {m.unit:<16} margin {margin}")
    hint = " (no limits given: use --limits reports/limits/NAME.yaml)" if not limits.limits else ""
    print(f"batch {record.outcome.upper()}{hint}: record {stored}, report {html}")
    return EXIT_OK if record.outcome in ("pass", "marginal", "not evaluated") else EXIT_ABORTED


def _noise_run(path, out_dir, calibrations) -> int:
    from bench.noise import analyze_noise
    from reports.noise_summary import format_noise_summary

    for r in analyze_noise(path, out_dir, calibrations):
        doc = json.loads(r.path.read_text())
        print(format_noise_summary(f"noise of {r.imu} (DUT {r.serial}), {r.duration_s:.0f} s at {r.rate_hz:g} Hz -> {r.path}",
                                   doc["channels"]))
    return EXIT_OK


def cmd_noise(args) -> int:
    calibrations = {}
    for item in args.calibration or []:
        imu, _, file = item.rpartition("=")
        calibrations[imu or "imu1"] = file
    return _noise_run(Path(args.run), args.out, calibrations)


def cmd_report(args) -> int:
    return _report(Path(args.run), _load_limits(args.limits), args.operator)


def _calibrate_run(path, out_dir, full_g: bool, header: bool = False) -> int:
    from bench.analyze import analyze_run

    return _report_calibrations(path, lambda: analyze_run(path, out_dir, full_g=full_g), header)


def _report_calibrations(path, analyse, header: bool = False) -> int:
    from analysis.deterministic import NotEnoughData
    from reports.calibration_file import c_header
    from reports.calibration_summary import format_summary

    try:
        results = analyse()
    except NotEnoughData as exc:
        print(f"bench: {path}: cannot calibrate: {exc}", file=sys.stderr)
        return EXIT_ABORTED
    for r in results:
        print(format_summary(f"calibration of {r.imu} (DUT {r.serial}) -> {r.path}", r.calibration, r.residuals))
        if header:
            target = r.path.with_name("calibration.h")
            target.write_text(c_header(json.loads(r.path.read_text())))
            print(f"  C header -> {target}")
    return EXIT_OK


def cmd_analyze(args) -> int:
    path = Path(args.input)
    if path.suffix.lower() == ".csv":
        from bench.recording import analyze_recording

        def report(text: str) -> None:
            print(text, file=sys.stderr if text.startswith("warning") else sys.stdout)

        return _report_calibrations(path, lambda: [analyze_recording(
            path, args.out, latitude_deg=args.latitude, height_m=args.height, full_g=args.full_g, dut=args.dut, report=report)],
            args.format == "c-header")
    return _calibrate_run(path, args.out, args.full_g, args.format == "c-header")


def cmd_export(args) -> int:
    from bench.analyze import run_recording
    from bench.recording import write_recording

    imu, columns = run_recording(args.run, args.imu)
    write_recording(args.csv, *columns)
    print(f"{imu}: {len(columns[0])} samples -> {args.csv}")
    return EXIT_OK


def cmd_runs(args) -> int:
    from bench.runstore import read_run_info

    folder = Path(args.dir)
    files = sorted(folder.glob("*.h5")) if folder.is_dir() else []
    if not files:
        print(f"no run files in {folder}")
        return EXIT_OK
    print(f"{'run id':<26}  {'status':<11}  {'mode':<8}  {'procedure':<14}  {'steps':>9}  {'started (UTC)':<24}  file")
    for f in files:
        try:
            info = read_run_info(f)
        except BenchError as exc:
            print(f"{'?':<26}  {'unreadable':<11}  {'':<8}  {'':<14}  {'':>9}  {'':<24}  {f} ({exc})")
            continue
        a = info.attrs
        steps = f"{a['steps_completed']}/{a['steps_planned']}"
        print(f"{a['run_id']:<26}  {info.shown_status:<11}  {a['mode']:<8}  {a['procedure_name'][:14]:<14}  {steps:>9}  "
              f"{a['started_utc']:<24}  {f}")
    return EXIT_OK


def cmd_show(args) -> int:
    from bench.runstore import read_run_info

    info = read_run_info(args.run)
    a = info.attrs
    print(f"run        {a['run_id']}  ({info.path})")
    print(f"status     {info.shown_status}" + (f": {a['abort_reason']}" if a.get("abort_reason") else ""))
    print(f"mode       {a['mode']}   software {a['software_version']}   seed {a['seed']}")
    print(f"procedure  {a['procedure_name']}  {a['procedure_path']}  sha256 {a['procedure_sha256'][:16]}...")
    print(f"station    {a['station_name']}  {a['station_path']}  sha256 {a['station_sha256'][:16]}...")
    print(f"operator   {a['operator'] or '-'}")
    print(f"times      created {a['created_utc']}  started {a['started_utc']}  ended {a['ended_utc'] or '-'}")
    print(f"table      stopped at the end: {a.get('table_stopped', '?')}")
    for name, imu in info.imus.items():
        total = sum(s.samples.get(name, 0) for s in info.steps)
        print(f"imu        {name}: serial {imu['serial']}, {imu['backend']}, {imu['sample_rate_hz']:g} Hz, {total} samples")
        link = {k[5:].replace("_", " "): v for k, v in imu.items() if k.startswith("link_")}
        if link:
            print("           link: " + ", ".join(f"{k} {v}" for k, v in link.items()))
    kinds: dict[str, int] = {}
    for s in info.steps:
        kinds[s.kind] = kinds.get(s.kind, 0) + 1
    print(f"steps      {len(info.steps)} stored of {a['steps_planned']} planned ("
          + ", ".join(f"{n} {k}" for k, n in kinds.items()) + ")")
    from bench.runstore import read_analysis

    done = [f"{name} ({', '.join(read_analysis(args.run, name))})" for name in ("calibration", "noise") if read_analysis(args.run, name)]
    print(f"analyses   {', '.join(done) if done else '-'}")
    ends = [s.t_end for s in info.steps if not math.isnan(s.t_end)]
    if ends:
        print(f"duration   {_duration(max(ends))} of run time")
    if args.steps:
        for s in info.steps:
            rec = 0.0 if math.isnan(s.record_start) else s.record_end - s.record_start
            print(f"  {s.index:>4} {s.kind:<8} {s.status:<10} {s.name[:36]:<36} t {s.t_start:9.2f}-{s.t_end:9.2f} s  "
                  f"record {rec:7.2f} s  samples {sum(s.samples.values())}")
    return EXIT_OK


FAULT_KINDS = ("corrupt", "drop", "silence", "table-fault", "stall", "mute-modbus")
DEFAULT_LINK_DIR = "/tmp/imu-bench-virtual"


def parse_fault(spec: str) -> tuple[float, str, str, float]:
    """``KIND[:TARGET[:PROBABILITY]][@SECONDS]`` -> (at_s, kind, target, probability)."""
    text, _, at = spec.partition("@")
    kind, _, rest = text.partition(":")
    target, _, prob = rest.partition(":")
    usage = ("expected KIND[:TARGET[:PROBABILITY]][@SECONDS], e.g. corrupt:imu1:0.01, silence:imu1@20, "
             f"table-fault:outer@30, stall:inner, mute-modbus@15; kinds: {', '.join(FAULT_KINDS)}")
    if kind not in FAULT_KINDS:
        raise BenchError(f"--fault {spec!r}: unknown kind {kind!r}; {usage}")
    try:
        at_s = float(at) if at else 0.0
        probability = float(prob) if prob else 1.0
    except ValueError:
        raise BenchError(f"--fault {spec!r}: {usage}") from None
    if kind in ("corrupt", "drop") and not 0 <= probability <= 1:
        raise BenchError(f"--fault {spec!r}: the probability must lie between 0 and 1")
    if kind != "mute-modbus" and not target:
        raise BenchError(f"--fault {spec!r}: {kind} needs a target ({'an IMU' if kind in ('corrupt', 'drop', 'silence') else 'an axis'})")
    return at_s, kind, target, probability


def cmd_simulate(args) -> int:
    import signal
    import threading

    from drivers.sim.virtual_bench import VirtualBench, VirtualBenchOptions

    config = load_station(args.station)
    if not config.simulated:
        raise BenchError(f"{config.path}: bench simulate serves a simulated station (simulated table and IMUs)")
    faults = sorted(parse_fault(f) for f in args.fault or [])
    for _, kind, target, _ in faults:
        names = [i.name for i in config.imus] if kind in ("corrupt", "drop", "silence") else list(config.table.axis_names)
        if target and target not in names:
            raise BenchError(f"--fault {kind}:{target}: no such {'IMU' if kind in ('corrupt', 'drop', 'silence') else 'axis'} "
                             f"in {config.path} (has {', '.join(names)})")
    try:
        datagram = int(args.datagram, 0)
    except ValueError:
        raise BenchError(f"--datagram {args.datagram!r}: expected an identifier such as 0x93") from None
    options = VirtualBenchOptions(port=args.port, rtu=args.rtu, datagram=datagram, link_dir=args.link_dir,
                                  seed=args.seed, word_order=args.word_order)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    bench = VirtualBench(config, options)
    try:
        bench.start()
        print(f"virtual bench {config.name}: Modbus TCP 127.0.0.1:{bench.tcp_port} (unit {options.unit})")
        for name, path in bench.device_paths().items():
            what = "Modbus RTU" if name == "table-rtu" else f"STIM300 0x{datagram:02X}"
            link = f" (link {Path(args.link_dir) / name})" if args.link_dir else ""
            print(f"  {name}: {what} on {path}{link}")
        text = bench.station_text("rtu" if args.rtu and args.station_transport == "rtu" else "tcp")
        if args.write_station:
            from bench.files import write_text_atomic

            write_text_atomic(Path(args.write_station), text)
            print(f"station file: {args.write_station}")
        else:
            print("station file (save it and pass it to bench run --station):\n" + text)
        print("ready; Ctrl-C stops the virtual bench", flush=True)
        start = bench.clock.now()
        for at_s, kind, target, probability in faults:
            if stop.wait(max(0.0, at_s - (bench.clock.now() - start))):
                break
            _inject(bench, kind, target, probability)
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


def _inject(bench, kind: str, target: str, probability: float) -> None:
    if kind == "corrupt":
        bench.corrupt(target, probability)
    elif kind == "drop":
        bench.drop(target, probability)
    elif kind == "silence":
        bench.silence(target)
    elif kind == "table-fault":
        bench.table_fault(target)
    elif kind == "stall":
        bench.stall(target)
    else:
        bench.mute_modbus()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench", description="Rate-table test bench for IMU calibration and acceptance.")
    p.add_argument("--version", action="version", version=f"bench {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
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
    run.add_argument("--limits", help="acceptance limits file: write report.json and report.html with PASS/FAIL")
    run.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    run.set_defaults(func=cmd_run)

    plan = sub.add_parser("plan", help="show the expanded steps, duration and limit violations; moves nothing")
    plan.add_argument("procedure")
    plan.add_argument("--station", help="station YAML file (default: the built-in simulated station)")
    plan.set_defaults(func=cmd_plan)

    analyze = sub.add_parser("analyze", help="calibrate the IMUs of a run file or of a recording CSV")
    analyze.add_argument("input", help="RUN.h5, or RECORDING.csv (see docs/csv-import.md)")
    analyze.add_argument("--out", help="folder for SERIAL/calibration.json (default: beside the input, named after it)")
    analyze.add_argument("--full-g", action="store_true", help="fit the full 3x3 gyro g-sensitivity instead of its diagonal")
    analyze.add_argument("--format", choices=("json", "c-header"), default="json",
                         help="c-header: also write SERIAL/calibration.h for firmware")
    analyze.add_argument("--latitude", type=float, help="CSV only: site latitude, deg (checks the reference's gravity)")
    analyze.add_argument("--height", type=float, default=0.0, help="CSV only: site height, m")
    analyze.add_argument("--dut", default="recording", help="CSV only: the DUT serial (default: 'recording')")
    analyze.set_defaults(func=cmd_analyze)

    report = sub.add_parser("report", help="acceptance record (report.json) and HTML report of a run")
    report.add_argument("run")
    report.add_argument("--limits", help="acceptance limits file (reports/limits/*.yaml)")
    report.add_argument("--operator", help="operator signing off (default: the run's)")
    report.set_defaults(func=cmd_report)

    noise = sub.add_parser("noise", help="Allan deviation, noise terms and Kalman bias tracking of a static run")
    noise.add_argument("run")
    noise.add_argument("--out", help="folder for SERIAL/noise.json (default: beside the run, named after it)")
    noise.add_argument("--calibration", action="append", metavar="[IMU=]FILE",
                       help="calibration.json to compensate an IMU's outputs before tracking (default IMU: imu1)")
    noise.set_defaults(func=cmd_noise)

    export = sub.add_parser("export", help="write one IMU of a run as a recording CSV (docs/csv-import.md)")
    export.add_argument("run")
    export.add_argument("csv")
    export.add_argument("--imu", help="IMU name (default: the first)")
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
    replay.set_defaults(func=cmd_replay)

    sim = sub.add_parser("simulate", help="serve the simulated bench over Modbus and STIM300 ptys for bench run --station")
    sim.add_argument("--station", help="simulated station to serve (default: the built-in one)")
    sim.add_argument("--port", type=int, default=5020, help="Modbus TCP port on 127.0.0.1 (0: any free port; default 5020)")
    sim.add_argument("--rtu", action="store_true", help="also serve Modbus RTU on a pty")
    sim.add_argument("--station-transport", choices=("tcp", "rtu"), default="tcp", help="which Modbus the station file uses")
    sim.add_argument("--datagram", default="0x93", help="STIM300 datagram identifier the IMUs send (default 0x93)")
    sim.add_argument("--word-order", choices=("big", "little"), default="big", help="float32 register word order")
    sim.add_argument("--seed", type=int, default=0, help="seed of the simulated IMUs' noise (default 0)")
    sim.add_argument("--link-dir", default=DEFAULT_LINK_DIR,
                     help=f"folder for stable links to the ptys (default {DEFAULT_LINK_DIR}, as stations/virtual-bench.yaml expects)")
    sim.add_argument("--write-station", metavar="FILE", help="write the station file for this bench to FILE")
    sim.add_argument("--fault", action="append", metavar="SPEC",
                     help="inject a fault: KIND[:TARGET[:PROBABILITY]][@SECONDS], kinds " + ", ".join(FAULT_KINDS))
    sim.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    sim.set_defaults(func=cmd_simulate)

    show = sub.add_parser("show", help="summarise one stored run")
    show.add_argument("run")
    show.add_argument("--steps", action="store_true", help="list every step")
    show.set_defaults(func=cmd_show)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s",
                        stream=sys.stderr)
    try:
        return args.func(args)
    except BenchError as exc:
        print(f"bench: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("bench: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into a pager or head that closed early
        sys.stderr.close()
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
