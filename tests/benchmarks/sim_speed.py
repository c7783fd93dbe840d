"""Benchmark: how much faster than real time the simulated bench runs.

Runs the shipped procedures through the real `bench run` command in a
subprocess (interpreter and CLI start-up included) on the built-in simulated
station at 1 kHz, and prints for each: simulated run time, wall time, the
ratio (target: calibration >= 500x real time), and for the 2 h static
procedure the wall time (target: under 10 s) and the child's peak memory
against the size of what it recorded (target: below it: neither the
recording nor the noise analysis that follows holds the record whole).
Both procedures end with their analyses, as `bench run` does them.

    python tests/benchmarks/sim_speed.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from bench.runstore import read_run_info  # noqa: E402


def run(procedure: str, out: Path) -> tuple[float, float, int, Path]:
    """Returns (simulated seconds, wall seconds, peak RSS bytes, run file)."""
    before = set(out.glob("*.h5"))
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "bench", "run", str(ROOT / "procedures" / procedure), "--out", str(out),
                          "--seed", "1", "-q"], cwd=ROOT, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    if status != 0:
        raise SystemExit(f"bench run {procedure} failed with status {status}")
    (path,) = set(out.glob("*.h5")) - before
    info = read_run_info(path)
    simulated = max(s.t_end for s in info.steps)
    return simulated, wall, usage.ru_maxrss * 1024, path


def main() -> int:
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        print(f"{'procedure':<20} {'simulated':>11} {'wall':>8} {'x real time':>12} {'peak RSS':>9} {'run file':>9}")
        for procedure, min_ratio, max_wall in (("calibration.yaml", 500.0, None), ("static.yaml", None, 10.0)):
            simulated, wall, rss, path = run(procedure, out)
            ratio = simulated / wall
            size = path.stat().st_size
            print(f"{procedure:<20} {simulated:10.0f}s {wall:7.2f}s {ratio:11.0f}x {rss / 2**20:8.0f}M {size / 2**20:8.0f}M")
            if min_ratio and ratio < min_ratio:
                print(f"  FAIL: {procedure} ran {ratio:.0f}x real time, target {min_ratio:.0f}x")
                ok = False
            if max_wall and wall > max_wall:
                print(f"  FAIL: {procedure} took {wall:.1f} s, target under {max_wall:.0f} s")
                ok = False
            if procedure == "static.yaml" and rss > size:
                print(f"  FAIL: peak memory {rss / 2**20:.0f} MiB is not below the {size / 2**20:.0f} MiB recorded")
                ok = False
            path.unlink()
    print("all targets met" if ok else "targets missed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
