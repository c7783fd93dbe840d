"""Benchmark: `bench reanalyze` throughput, in one process against a local Dask
cluster on this machine, the bytes a run's re-analysis reads, the
scheduler's overhead per task and the database's time per run; and from
them the model of what 10^5 runs on N workers cost (docs/production-data.md).

    python tests/benchmarks/reanalysis.py [--runs N] [--workers W] [--bandwidth MB/s]

Makes N quick calibrations signed off against limits on the built-in
simulated station (1 kHz) in a temporary folder, then re-analyses them
twice under new ids: ``--workers 0`` (this process, no Dask) and a local
cluster of W worker processes, and the CPU time each used. Target: the
cluster, its start-up left out, at least 1.25x the single process on 2
cores (which already draws half of each certificate's figures on the second
core); missed, it says so and exits 1.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from operator import neg
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from bench.db.engine import Target, open_database  # noqa: E402
from bench.db.index import read_entry, write_entry  # noqa: E402
from bench.db.sync import run_files  # noqa: E402
from bench.reanalysis import reanalyze  # noqa: E402

# the single process already draws half of each certificate's figures on the second core (reports/figures.py):
# on 2 cores a cluster of 2 workers can at most add what that leaves idle
TARGET = 1.25


def cpu_seconds() -> float:
    """User and system time of this process and of its children that have ended."""
    me, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + children.ru_utime + children.ru_stime


def make_runs(folder: Path, n: int, db: str) -> list[Path]:
    procs = []
    for i in range(n):
        procs.append(subprocess.Popen([sys.executable, "-m", "bench", "run", str(ROOT / "procedures" / "quick-calibration.yaml"),
                                       "--out", str(folder), "--seed", str(i), "--dut", f"B-{i}", "-q", "--db", db,
                                       "--limits", str(ROOT / "reports" / "limits" / "tactical-mems.yaml")],
                                      cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        if len(procs) >= 2:
            procs.pop(0).wait()
    for p in procs:
        p.wait()
    return run_files(folder)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=16)
    p.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    p.add_argument("--bandwidth", type=float, default=110.0, help="shared file system read bandwidth for the model, MB/s "
                   "(110: 1 Gbit/s Ethernet; 1100: 10 Gbit/s)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        db = f"sqlite:///{tmp / 'results.sqlite'}"
        target = Target(db, "benchmark")
        t0 = time.perf_counter()
        paths = make_runs(tmp / "runs", args.runs, db)
        print(f"{len(paths)} runs made in {time.perf_counter() - t0:.0f} s "
              f"({sum(p.stat().st_size for p in paths) / len(paths) / 1e6:.1f} MB each)")

        cpu = cpu_seconds()
        serial = reanalyze(paths, tmp / "re", "serial", None, target, workers=0)
        cores_serial = (cpu_seconds() - cpu) / serial.wall_s
        t_run = statistics.median(o.seconds for o in serial.done)
        read = statistics.median(o.bytes_read for o in serial.done)
        size = statistics.median(p.stat().st_size for p in paths)
        rate_serial = len(serial.done) / serial.wall_s * 60

        from distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", silence_logs=50)
        client = Client(cluster)
        tasks = 2000
        t0 = time.perf_counter()
        client.gather(client.map(neg, range(tasks), pure=False))
        overhead = (time.perf_counter() - t0) / tasks
        client.close()
        cluster.close()

        cpu = cpu_seconds()
        dask = reanalyze(paths, tmp / "re", "dask", None, target, workers=args.workers)
        cores_dask = (cpu_seconds() - cpu) / dask.wall_s
        startup = dask.startup_s
        steady = max(dask.wall_s - startup, 1e-9)
        rate_dask = len(dask.done) / steady * 60

        fresh = Target(f"sqlite:///{tmp / 'writes.sqlite'}", "benchmark")
        engine = open_database(fresh)
        with engine.begin() as c:  # the runs' own rows first, as a re-analysis finds them
            for path in paths:
                write_entry(c, read_entry(path))
        t0 = time.perf_counter()
        for o in serial.done:
            with engine.begin() as c:
                write_entry(c, o.entry)
        t_db = (time.perf_counter() - t0) / len(serial.done)
        engine.dispose()
        failed = len(serial.failed) + len(dask.failed)

    print(f"single process: {len(serial.done)} runs in {serial.wall_s:.1f} s, {rate_serial:.1f} runs/min "
          f"(median {t_run:.2f} s a run; {read / 1e6:.0f} MB read a run; {cores_serial:.2f} cores busy on average)")
    print(f"local cluster, {args.workers} workers: {len(dask.done)} runs in {dask.wall_s:.1f} s, of it {startup:.1f} s "
          f"starting the cluster and its workers' imports; {rate_dask:.1f} runs/min without it, {rate_dask / rate_serial:.2f}x; "
          f"{cores_dask:.2f} cores busy on average")
    print(f"scheduler overhead: {overhead * 1e3:.2f} ms a task ({tasks} no-op tasks); database: {t_db * 1e3:.1f} ms a run "
          "(SQLite, one transaction)")
    n = 1e5
    bandwidth = args.bandwidth * 1e6
    t_worker = args.workers * 60.0 / rate_dask  # a run's time on one worker of a busy cluster
    print(f"model of 10^5 runs like these: a run {t_worker:.2f} s on one worker (the cluster's rate above), "
          f"{size / 1e6:.0f} MB of run file (read {read / size:.1f} times: {read / 1e6:.0f} MB; a shared file system's "
          f"client cache serves all but the first), shared file system {args.bandwidth:g} MB/s:")
    for workers in (2, 8, 32, 128, 512):
        compute = n * t_worker / workers
        io = n * size / bandwidth
        serial_part = n * (overhead + t_db)  # the scheduler and the one client writing the database
        total = max(compute, io, serial_part)
        bound = "compute" if total == compute else "I/O" if total == io else "scheduler + database"
        print(f"  {workers:4d} workers: {total / 3600:6.1f} h ({bound}-bound; compute {compute / 3600:.1f} h, "
              f"I/O {io / 3600:.1f} h (uncached {n * read / bandwidth / 3600:.1f} h), scheduler + database "
              f"{serial_part / 3600:.2f} h)")
    print(f"  I/O-bound from {bandwidth * t_worker / size:.0f} workers on ({bandwidth * t_worker / read:.0f} if every read "
          f"reached the file system); the scheduler and database from {t_worker / (overhead + t_db):.0f}")
    if failed:
        print(f"FAIL: {failed} runs failed")
        return 1
    if rate_dask / rate_serial < TARGET:
        print(f"FAIL: the local cluster ran {rate_dask / rate_serial:.2f}x the single process, target {TARGET}x")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
