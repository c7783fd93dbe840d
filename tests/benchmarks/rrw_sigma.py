"""Benchmark: is the rate random walk's sigma the scatter of its estimates?

Gyro x of the ``rrw-x`` scenario of ``noise_coverage.py`` (the paper's IMU
plus K = 20 deg/h/sqrt(h), 2 h), fitted over many seeds: the standard
deviation of the estimates of K against the median reported sigma, and
against the sigma the same fit gives with the Allan variances' covariance of
the *true* spectrum (an oracle: what remains is the covariance model's, not
the fitted parameters').

    python tests/benchmarks/rrw_sigma.py [--rate 1000] [--seeds 120] [--jobs 2]

Also: the forced model's scatter over all seeds (unconditional), and the
coverage a right sigma would have once the seeds in which the term does not
enter are left out. Exits non-zero when the scatter is not within 15 % of
the median reported sigma. Figures in docs/noise.md.
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import norm

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from tests.benchmarks.noise_coverage import SCENARIOS, simulate, truth  # noqa: E402


def one(job: tuple[int, float]) -> tuple[float, float, float, float, float]:
    """(K estimate, its reported sigma, its oracle sigma, K and sigma of the
    forced model) of one seed; the first three NaN where K was not estimated.
    The forced model is white noise, Gauss-Markov and rate random walk fitted
    whatever the selection says, under the oracle covariance: its scatter is
    unconditional, that of the selected estimates is conditional on the term
    having entered, which cuts off the low tail."""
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
    tau = np.asarray(adev.taus_s)
    true = {"random_walk": t["random_walk"] ** 2, "rate_random_walk": t["rate_random_walk"] ** 2,
            "gauss_markov": t["gm_sigma"] ** 2}
    cov = avar_covariance(np.round(tau * fs), np.asarray(adev.n_terms, float), spectrum(true, t["gm_tau"], fs))
    problem = _Problem(tau, adev.adev ** 2, cov, (T_MIN_SAMPLES / fs, tau[-1] / 2), fs)

    def k_and_sigma(fit) -> tuple[float, float]:
        names, c = problem.covariance(fit)
        if "rate_random_walk" not in names:
            return 0.0, math.nan
        i = names.index("rate_random_walk")
        q = fit.coef[fit.terms.index("rate_random_walk")]
        return math.sqrt(q), math.sqrt(c[i, i]) / (2 * math.sqrt(q))

    forced = k_and_sigma(problem.fit(("random_walk", "gauss_markov", "rate_random_walk")))
    if k.status != "estimated":
        return math.nan, math.nan, math.nan, *forced
    return k.value, k.sigma, k_and_sigma(problem.fit(tuple(name for name, _ in terms.fitted)))[1], *forced


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--seeds", type=int, default=120)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    with ProcessPoolExecutor(args.jobs) as pool:
        everything = np.array(list(pool.map(one, [(s, args.rate) for s in range(args.seeds)])))
    k = truth("rrw-x", 0)["rate_random_walk"]
    forced, forced_sigma = everything[:, 3], everything[:, 4]
    rows = everything[np.isfinite(everything[:, 0])]
    value, sigma, oracle = rows[:, 0], rows[:, 1], rows[:, 2]
    scatter = float(value.std(ddof=1))
    ratio = scatter / float(np.median(sigma))
    z = (value - k) / sigma
    print(f"{args.rate:g} Hz, 2 h, K = 20 deg/h/sqrt(h) on gyro x: estimated in {len(rows)} of {args.seeds} seeds")
    print(f"  scatter of the estimates / true K        {scatter / k:.3f}  (its own standard error about "
          f"{scatter / k / math.sqrt(2 * (len(rows) - 1)):.3f})")
    print(f"  median reported sigma / true K           {np.median(sigma) / k:.3f}   within 1 sigma {np.mean(abs(z) < 1):.1%}")
    print(f"  median oracle sigma / true K             {np.nanmedian(oracle) / k:.3f}")
    zf = (forced - k) / forced_sigma
    print(f"  forced model, oracle covariance, all {len(forced)} seeds: scatter / K {forced.std(ddof=1) / k:.3f}, "
          f"median sigma / K {np.nanmedian(forced_sigma) / k:.3f}, within 1 / 2 sigma {np.mean(abs(zf) < 1):.1%} / "
          f"{np.mean(abs(zf) < 2):.1%}")
    # a Gaussian estimate whose sigma is right, reported only above its lower (1 - found) quantile: how often
    # is it within 1 and 2 sigma of the truth?
    found = len(rows) / len(everything)
    cut = norm.ppf(1.0 - found)
    print(f"  a right sigma, cut where the term does not enter ({1 - found:.0%}): within 1 / 2 sigma "
          f"{(norm.cdf(1) - norm.cdf(cut)) / found:.1%} / {(norm.cdf(2) - norm.cdf(cut)) / found:.1%}; "
          f"observed {np.mean(abs(z) < 1):.1%} / {np.mean(abs(z) < 2):.1%}")
    print(f"  scatter / median reported sigma          {ratio:.3f}  (target 0.85-1.15)")
    ok = 0.85 <= ratio <= 1.15
    print("target met" if ok else "target missed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
