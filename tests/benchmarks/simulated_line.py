"""A simulated production line: many units calibrated and signed off on
several stations into one results database, one station's fixture drifting.

Each unit is a simulated IMU of its own: its true errors are drawn around
the built-in unit's (bias, scale factor, misalignment, g-sensitivity; seed
= unit number), written into a station file per unit (the simulated DUT
lives in the station's ``imus`` entry). Units go round the stations in
turn, ``--parallel`` at once, each through the real command:

    bench run procedures/quick-calibration.yaml --station UNIT.yaml --dut SERIAL
              --limits tests/benchmarks/line-limits.yaml --db URL ...

A unit that does not pass is tested once more (a retest, as a line does):
first-pass and final yield then differ. On ``--drift-station`` the fixture
starts to tilt about z at ``--drift-from`` (the unit's index) by
``--drift-rate`` per unit: a mounting error the calibration cannot tell
from the unit's own misalignment, so that station's measured xy / yx
misalignments (accelerometer and gyroscope alike) walk away, the control
chart's to catch.

    python tests/benchmarks/simulated_line.py --units 200 --out /tmp/line
    bench spc --db sqlite:////tmp/line/line.sqlite --measurement 'gyro.misalignment.*'

Prints the time it took and the database it wrote.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
STATION = ROOT / "bench" / "stations" / "simulated.yaml"
PROCEDURE = ROOT / "procedures" / "quick-calibration.yaml"
LIMITS = Path(__file__).with_name("line-limits.yaml")
PAIRS = ("xy", "xz", "yx", "yz", "zx", "zy")


def unit_station(station: str, serial: str, unit: int, drift_mrad: float, rate_hz: float) -> str:
    """The station file of ``station`` with unit ``unit`` on its fixture (YAML text)."""
    doc = yaml.safe_load(STATION.read_text())
    rng = np.random.default_rng(unit)
    doc["station"] = station
    doc["description"] = f"simulated production station {station}"
    imu = doc["imus"][0]
    imu["serial"] = serial
    imu["sample_rate"] = f"{rate_hz:g} Hz"
    sim = imu["simulation"]

    def mis(spread_mrad):
        values = {p: rng.normal(0.0, spread_mrad) for p in PAIRS}
        values["xy"] += drift_mrad  # the fixture's tilt about z: +xy, -yx in both triads
        values["yx"] -= drift_mrad
        return {p: f"{v:.4f} mrad" for p, v in values.items()}

    sim["accelerometer"].update(
        bias=[f"{v:.2f} mg" for v in rng.normal(300.0, 60.0, 3)],
        scale_factor=[f"{v:.0f} ppm" for v in rng.normal(4000.0, 1200.0, 3)],
        misalignment=mis(1.2))
    sim["gyroscope"].update(
        bias=[f"{v:.4f} deg/s" for v in rng.normal(1.3, 0.4, 3)],
        scale_factor=[f"{v:.0f} ppm" for v in rng.normal(11000.0, 1600.0, 3)],
        misalignment=mis(1.5),
        g_sensitivity=[f"{v:.4f} deg/s/g" for v in rng.normal(0.05, 0.01, 3)])
    return yaml.safe_dump(doc, sort_keys=False)


def run_unit(args, unit: int, attempt: int) -> tuple[int, int, float]:
    """Calibrate and sign off one unit; (unit, exit code, seconds)."""
    stations = [f"line-{i + 1}" for i in range(args.stations)]
    station = stations[unit % args.stations]
    drift = args.drift_rate * max(0, unit - args.drift_from) if station == args.drift_station else 0.0
    serial = f"IMU-{unit:05d}"
    path = args.out / "stations" / f"{serial}-{attempt}.yaml"
    path.write_text(unit_station(station, serial, unit, drift, args.rate))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "bench", "run", str(PROCEDURE), "--station", str(path), "--dut", serial,
                        "--limits", str(LIMITS), "--out", str(args.out / "runs"), "--db", args.db, "-q",
                        "--seed", str(1000 * attempt + unit), "--operator", f"operator-{1 + unit % 2}"],
                       cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if r.returncode not in (0, 1) or "warning: results database" in r.stderr:
        raise SystemExit(f"unit {unit} attempt {attempt}: bench run failed ({r.returncode}): {r.stderr[-2000:]}")
    return unit, r.returncode, time.perf_counter() - t0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--units", type=int, default=200)
    p.add_argument("--stations", type=int, default=3)
    p.add_argument("--drift-station", default="line-2")
    p.add_argument("--drift-from", type=int, default=100, help="unit index where the fixture starts to tilt")
    p.add_argument("--drift-rate", type=float, default=0.06, help="mrad of tilt per unit from then on")
    p.add_argument("--rate", type=float, default=250.0, help="the units' sample rate, Hz")
    p.add_argument("--parallel", type=int, default=len(os.sched_getaffinity(0)))
    p.add_argument("--out", type=Path, required=True, help="new folder for the runs, station files and database")
    p.add_argument("--db", help="results database URL (default: OUT/line.sqlite)")
    args = p.parse_args()
    args.out = args.out.resolve()
    (args.out / "stations").mkdir(parents=True)
    args.db = args.db or f"sqlite:///{args.out / 'line.sqlite'}"
    t0 = time.perf_counter()
    with ThreadPoolExecutor(args.parallel) as pool:
        first = list(pool.map(lambda u: run_unit(args, u, 1), range(args.units)))
        retest = [u for u, code, _ in first if code != 0]
        again = list(pool.map(lambda u: run_unit(args, u, 2), retest))
    wall = time.perf_counter() - t0
    seconds = [s for _, _, s in first + again]
    print(f"{args.units} units on {args.stations} stations, {len(retest)} retested, {len(first) + len(again)} runs in "
          f"{wall:.0f} s ({args.parallel} at once; {np.median(seconds):.1f} s per run, median); database {args.db}")
    on_it = [u for u in range(args.units) if f"line-{u % args.stations + 1}" == args.drift_station]
    last = args.drift_rate * max(0, on_it[-1] - args.drift_from) if on_it else 0.0
    print(f"drift: {args.drift_station}'s fixture from unit {args.drift_from}, {args.drift_rate:g} mrad per unit "
          f"({last:.1f} mrad at its last unit)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
