"""Does the time between the sessions of a resumed hardware run move the
calibration's sigmas? In-process model, in virtual time: session 1 runs
``calibration.yaml`` on the simulated bench until a table fault at step K;
GAP seconds pass, in which the IMU's Gauss-Markov biases decorrelate, so
session 2 continues on a fresh IMU state. Its stored times are either true
(the clock counts the gap, as ``bench run --resume`` does now) or squeezed to
1 s (as its clock did before); the data are the same. JUMP_MG, if given,
shifts the accelerometer biases of session 2 by JUMP_MG * (1, -1, 0.5) mg, as
an IMU powered off and on between the sessions would (its turn-on bias).
Prints the z-scores (estimate - truth) / sigma of all 27 parameters over the
seeds, and the accelerometer's fitted error correlation time, for the
calibration with one bias over the run and with a bias per session (what
``bench analyze`` does for a resumed hardware run).

    python tests/benchmarks/resume_gap.py [K] [GAP_S] [SEEDS] [STATION] [JUMP_MG]

The figures are in docs/replay-and-resume.md (a resumed hardware run's clock).
"""

from __future__ import annotations

import logging
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from analysis.deterministic import calibrate
from bench.analyze import run_step_means
from bench.assembly import build_station
from bench.operator import AutoOperator
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.resume import resume_point
from bench.runner import run_plan
from bench.events import EventStream
from bench.runstore import RunRecorder, RunWriter
from bench.sequencer import Sequencer
from bench.station import load_station
from common.clock import VirtualClock

ROOT = Path(__file__).resolve().parents[2]


def resumed_run(config, seed: int, k: int, gap: float, true_times: bool, out: Path,
                jump_mg: float = 0.0) -> list[tuple[np.ndarray, float]]:
    """z-scores of a run faulted at step ``k`` and resumed ``gap`` s later, and
    the accelerometer's error correlation time, s, calibrated with one bias
    and with a bias per session (the true bias: the last session's)."""
    plan = compile_plan(load_procedure(ROOT / "procedures" / "calibration.yaml"), config)
    first = build_station(config, seed, VirtualClock())
    fault_at = plan.steps[k].estimated_start + 3.0
    read_states = first.table.read_states

    def faulting():
        if first.clock.now() > fault_at:
            first.table.inject_fault("middle")
        return read_states()

    first.table.read_states = faulting
    outcome = run_plan(plan, out, AutoOperator(), seed=seed, station=first)
    assert outcome.result.status == "aborted", outcome.result
    point = resume_point(outcome.path)
    clock = VirtualClock()
    clock.set(point.last_time + (gap if true_times else 1.0))
    imu = config.imus[0]
    jumped = replace(imu.truth, accel_bias=imu.truth.accel_bias + np.array([1.0, -1.0, 0.5]) * jump_mg * 9.80665e-3)
    second = build_station(replace(config, imus=(replace(imu, truth=jumped), *config.imus[1:])), seed + 100_000,
                           clock)  # other noise, as after minutes of drift
    writer = RunWriter.resume(outcome.path, point.plan, point.first_step, "benchmark")
    events = EventStream((RunRecorder(writer),))
    assert Sequencer(point.plan, second, AutoOperator(), events, first_step=point.first_step).run().status == "complete"
    second.close()
    steps = run_step_means(outcome.path)["imu1"]
    truth = config.imus[0].truth
    true = np.concatenate([jumped.accel_bias, truth.accel_matrix.ravel(), truth.gyro_bias, truth.gyro_matrix.ravel(),
                           np.diag(truth.g_sensitivity)])  # the bias as in the last session
    out = []
    for sessions in (False, True):
        cal = calibrate([replace(s, session=1 + (int(s.label.split(":")[0]) >= point.first_step)) if sessions else s
                         for s in steps])
        a, g = cal.accelerometer, cal.gyroscope
        value = np.concatenate([a.bias, a.matrix.ravel(), g.bias, g.matrix.ravel(), np.diag(g.g_sensitivity)])
        sigma = np.concatenate([a.bias_sigma, a.matrix_sigma.ravel(), g.bias_sigma, g.matrix_sigma.ravel(),
                                np.diag(g.g_sensitivity_sigma)])
        out.append(((value - true) / sigma, a.tau))
    return out


def main(k: int = 14, gap: float = 900.0, seeds: int = 4, station: str | None = None, jump_mg: float = 0.0) -> None:
    logging.disable(logging.CRITICAL)
    config = load_station(station)
    with tempfile.TemporaryDirectory() as tmp:
        for true_times in (False, True):
            runs = [resumed_run(config, seed, k, gap, true_times, Path(tmp) / f"{true_times}-{seed}", jump_mg)
                    for seed in range(1, seeds + 1)]
            for model in (0, 1):
                z, taus = np.array([r[model][0] for r in runs]), [r[model][1] for r in runs]
                label = ("true times" if true_times else "squeezed to 1 s") + (", a bias per session" if model else
                                                                                ", one bias")
                print(f"{label:<36}: fault at step {k}, {gap:g} s gap, {seeds} seeds: max |z| {np.abs(z).max():.1f}, "
                      f"beyond 3 sigma {int((np.abs(z) > 3).sum())} of {z.size}, rms z {np.sqrt(np.mean(z ** 2)):.2f}, "
                      f"accel tau {', '.join(f'{t:.3g}' for t in taus)} s")

if __name__ == "__main__":
    args = sys.argv[1:]
    main(int(args[0]) if args else 14, float(args[1]) if len(args) > 1 else 900.0,
         int(args[2]) if len(args) > 2 else 4, args[3] if len(args) > 3 and args[3] != "-" else None,
         float(args[4]) if len(args) > 4 else 0.0)
