"""Crash safety by measurement: SIGKILL a real ``bench run`` at random
moments, then check what the file holds and resume it.

For each kill: does a run file exist and open with h5py; is it marked
``running``; is every step marked complete intact (``bench.runstore.check_run``:
lengths match, times and counters increase, no zero-filled rows); how many
rows of the step in flight are torn (stored but not valid); does
``bench run --resume`` finish it; and does the finished file hold exactly the
data of an uninterrupted run with the same seed.

    python tests/benchmarks/kill_safety.py [KILLS]

``tests/test_crash_safety.py`` runs the same harness with fewer kills.
"""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SEED = 11
# quick-calibration with 20 s records and no analysis: the process spends most of its time running the steps
PROCEDURE = (ROOT / "procedures" / "quick-calibration.yaml").read_text().replace("record: 2 s", "record: 20 s").replace(
    "analyses: [calibration]\n", "")


def bench(*args, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", *args], cwd=ROOT, capture_output=True, text=True, **kwargs)


def start_run(procedure: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bench", "run", str(procedure), "--seed", str(SEED), "--out", str(out), "-q"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def step_data(path: Path) -> dict[str, np.ndarray]:
    """Every dataset of every stored step, and the record windows, by name."""
    out = {}
    with h5py.File(path, "r") as f:
        for key, g in f["steps"].items():
            for attr in ("status", "record_start", "record_end", "settled_at"):
                if attr in g.attrs:
                    out[f"{key}/@{attr}"] = np.asarray(g.attrs[attr])
            for name, ds in _datasets(g):
                out[f"{key}/{name}"] = ds[()]
    return out


def _same(x, y) -> bool:
    x, y = np.asarray(x), np.asarray(y)
    return np.array_equal(x, y, equal_nan=x.dtype.kind == "f" and y.dtype.kind == "f")  # no temperature: NaN both


def _datasets(group: h5py.Group) -> list[tuple[str, h5py.Dataset]]:
    found: list[tuple[str, h5py.Dataset]] = []
    group.visititems(lambda name, obj: found.append((name, obj)) if isinstance(obj, h5py.Dataset) else None)
    return found


def differences(a: dict, b: dict) -> list[str]:
    """Keys whose values differ (or that only one side has)."""
    return [k for k in sorted(set(a) | set(b)) if k not in a or k not in b or not _same(a[k], b[k])]


@dataclass
class KillOutcome:
    delay: float
    file: bool = False
    opens: bool = False
    status: str = ""
    complete_steps: int = 0
    intact: bool = True
    torn_rows: int = 0
    resumed: str = ""  # "" not needed, "ok", or the failure
    equal: bool | None = None


def kill_and_resume(procedure: Path, work: Path, delay: float, reference: dict, from_file: bool = False) -> KillOutcome:
    """SIGKILL a run ``delay`` s after its process started (``from_file``: after its run
    file appeared, which a loaded machine delays by more than the run lasts), then
    check and resume what it left."""
    from bench.runstore import check_run

    out = work / f"kill-{delay:.3f}-{random.getrandbits(24):06x}"
    proc = start_run(procedure, out)
    while from_file and proc.poll() is None and not list(out.glob("*.h5")):
        time.sleep(0.002)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    outcome = KillOutcome(delay)
    files = sorted(out.glob("*.h5"))
    if not files:
        return outcome  # killed before the run file was created: nothing to lose
    path = files[0]
    outcome.file = True
    try:
        with h5py.File(path, "r") as f:
            outcome.status = str(f.attrs["status"])
        checks = check_run(path)
        outcome.opens = True
    except Exception as exc:  # noqa: BLE001 - what a crash can do to a file is what we measure
        outcome.resumed = f"unreadable: {exc}"
        return outcome
    outcome.complete_steps = sum(c.status == "complete" for c in checks)
    outcome.intact = all(c.intact for c in checks if c.status == "complete")
    outcome.torn_rows = sum(c.rows[k] - c.valid[k] for c in checks if c.status != "complete" for k in c.rows)
    if outcome.status in ("running", "aborted"):
        r = bench("run", "--resume", str(path), "-q", timeout=300)
        outcome.resumed = "ok" if r.returncode == 0 else f"exit {r.returncode}: {r.stderr.strip()[-300:]}"
    outcome.equal = not differences(step_data(path), reference)
    return outcome


def run_seconds(path: Path) -> float:
    """Wall-clock seconds from a run file's creation to its run's end (its UTC stamps)."""
    from datetime import datetime

    with h5py.File(path, "r") as f:
        created, ended = (datetime.fromisoformat(str(f.attrs[k]).replace("Z", "+00:00")) for k in ("created_utc", "ended_utc"))
    return (ended - created).total_seconds()


def reference_run(procedure: Path, work: Path) -> tuple[dict, float, float]:
    """The uninterrupted run's data, when its file appeared and when the process ended (s after start);
    ``run_seconds`` of its file says when within that the run itself ended (the rest is the report)."""
    t0 = time.monotonic()
    proc = start_run(procedure, work / "reference")
    created = None
    while proc.poll() is None:
        if created is None and list((work / "reference").glob("*.h5")):
            created = time.monotonic() - t0
        time.sleep(0.005)
    elapsed = time.monotonic() - t0
    assert proc.returncode == 0
    return step_data(next((work / "reference").glob("*.h5"))), created or 0.0, elapsed


def main(kills: int = 100) -> None:
    rng = random.Random(1)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        procedure = work / "kill-test.yaml"
        procedure.write_text(PROCEDURE)
        reference, created, elapsed = reference_run(procedure, work)
        print(f"uninterrupted run: file created at {created:.2f} s, process ended at {elapsed:.2f} s; "
              f"{kills} kills uniformly in between")
        outcomes = [kill_and_resume(procedure, work, rng.uniform(created, elapsed), reference) for _ in range(kills)]
    with_file = [o for o in outcomes if o.file]
    print(f"run file present        {len(with_file)} of {kills} (the rest were killed before creating it)")
    print(f"opens with h5py         {sum(o.opens for o in with_file)} of {len(with_file)}")
    print(f"marked running          {sum(o.status == 'running' for o in with_file)} (complete: {sum(o.status == 'complete' for o in with_file)})")
    print(f"complete steps intact   {sum(o.intact for o in with_file)} of {len(with_file)}")
    print(f"kills with torn rows in the step in flight: {sum(o.torn_rows > 0 for o in with_file)} "
          f"({sum(o.torn_rows for o in with_file)} rows)")
    resumed = [o for o in with_file if o.resumed]
    print(f"resumed to completion   {sum(o.resumed == 'ok' for o in resumed)} of {len(resumed)}")
    print(f"equal to uninterrupted  {sum(bool(o.equal) for o in with_file)} of {len(with_file)}")
    for o in with_file:
        if not (o.opens and o.intact and o.equal and o.resumed in ("", "ok")):
            print("  problem:", o)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100)
