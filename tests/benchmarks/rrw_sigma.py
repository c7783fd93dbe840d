"""Benchmark: is the rate random walk's sigma the scatter of its estimates?

Gyro x of the ``rrw-x`` scenario of ``noise_coverage.py`` (the paper's IMU
plus K = 20 deg/h/sqrt(h), 2 h), fitted over many seeds: the standard
deviation of the estimates of K against the median reported sigma, and
against the sigma the same fit gives with the Allan variances' covariance of
the *true* spectrum (an oracle: what remains is the covariance model's, not
the fitted parameters').

    python tests/benchmarks/rrw_sigma.py [--rate 1000] [--seeds 40] [--jobs 2]

Exits non-zero when the scatter is not within 15 % of the median reported
sigma. Figures in docs/noise.md.
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from tests.benchmarks.noise_coverage import SCENARIOS, simulate, truth  # noqa: E402


def one(job: tuple[int, float]) -> tuple[float, float, float] | None:
    """(K estimate, its reported sigma, its oracle sigma) of one seed, None if K was not estimated."""
    from analysis.allan import overlapping_adev
    from analysis.allan_covariance import avar_covariance
    from analysis.noise_terms import T_MIN_SAMPLES, _Problem, fit_noise_terms, octave_taus, spectrum

    seed, fs = job
    rng = np.random.default_rng([seed, SCENARIOS.index("rrw-x")])  # gyro x is the scenario's first channel
    n = int(7200 * fs)
    t = truth("rrw-x", 0)
    adev = overlapping_adev(simulate(t, fs, n, rng), fs, taus_s=octave_taus(n, fs))
    terms = fit_noise_terms(adev, fs)
    k = terms["rate_random_walk"]
    if k.status != "estimated":
        return None
    tau = np.asarray(adev.taus_s)
    true = {"random_walk": t["random_walk"] ** 2, "rate_random_walk": t["rate_random_walk"] ** 2,
            "gauss_markov": t["gm_sigma"] ** 2}
    cov = avar_covariance(np.round(tau * fs), np.asarray(adev.n_terms, float), spectrum(true, t["gm_tau"], fs))
    problem = _Problem(tau, adev.adev ** 2, cov, (T_MIN_SAMPLES / fs, tau[-1] / 2), fs)
    fit = problem.fit(tuple(name for name, _ in terms.fitted))
    names, c = problem.covariance(fit)
    if "rate_random_walk" not in names:
        return k.value, k.sigma, math.nan
    i = names.index("rate_random_walk")
    q = fit.coef[fit.terms.index("rate_random_walk")]
    return k.value, k.sigma, math.sqrt(c[i, i]) / (2 * math.sqrt(q))


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--seeds", type=int, default=40)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = [r for r in pool.map(one, [(s, args.rate) for s in range(args.seeds)]) if r is not None]
    k = truth("rrw-x", 0)["rate_random_walk"]
    value, sigma, oracle = (np.array(c) for c in zip(*rows))
    scatter = float(value.std(ddof=1))
    ratio = scatter / float(np.median(sigma))
    z = (value - k) / sigma
    print(f"{args.rate:g} Hz, 2 h, K = 20 deg/h/sqrt(h) on gyro x: estimated in {len(rows)} of {args.seeds} seeds")
    print(f"  scatter of the estimates / true K        {scatter / k:.3f}  (its own standard error about "
          f"{scatter / k / math.sqrt(2 * (len(rows) - 1)):.3f})")
    print(f"  median reported sigma / true K           {np.median(sigma) / k:.3f}   within 1 sigma {np.mean(abs(z) < 1):.1%}")
    print(f"  median oracle sigma / true K             {np.nanmedian(oracle) / k:.3f}")
    print(f"  scatter / median reported sigma          {ratio:.3f}  (target 0.85-1.15)")
    ok = 0.85 <= ratio <= 1.15
    print("target met" if ok else "target missed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
