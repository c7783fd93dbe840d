"""Benchmark: do the noise fit's terms and uncertainties hold against truth?

Simulates static records (2 h at 1 kHz by default) of six channels with
known noise, written here from the docs' conventions (white noise of
one-sided density D: per-sample sigma D sqrt(fs/2); a Gauss-Markov bias as
the exact AR(1) of its sigma and correlation time; rate random walk K as the
cumulative sum of white steps K / sqrt(fs); flicker B as 1/f noise of
two-sided density B^2 / (2 pi f), FFT-shaped), fits them with
``analysis.noise_terms`` (octave taus) and counts, over the seeds:

- coverage: the fraction of estimated terms within 1 and 2 of their sigmas
  of truth (nominal 68.3 % and 95.4 %), per term over every channel that has it;
- spurious: terms estimated where the truth has none (target <= 5 %), and the
  terms injected on one axis found on another;
- detection: injected terms estimated; when not, whether their 95 % upper
  bound holds the truth;
- the Allan deviation's 68.3 % bounds (from the fitted model's degrees of
  freedom) against the true Allan deviation at every shown tau.

Scenarios: ``paper`` (Table III: gyro 0.005 deg/s, 15 s, 0.0015 deg/s/sqrt(Hz);
accelerometer 0.5 mg, 1 s, 0.00027 g/sqrt(Hz)), ``white`` (the densities only),
``rrw-x`` (paper plus K = 20 deg/h/sqrt(h) on gyro x), ``flicker-y`` (paper plus
B = 10.8 deg/h on gyro y).

    python tests/benchmarks/noise_coverage.py [--seeds 30] [--first-seed 0] [--seconds 7200] [--rate 1000] [--jobs 2] [--scenarios rrw-x,...]

Exits non-zero if a target is missed. Figures in docs/noise.md.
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
from analysis.noise_terms import REPORTED  # noqa: E402
D, G0 = math.pi / 180, 9.80665
CHANNELS = ("gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z")
PAPER = {"sigma": [0.005 * D] * 3 + [0.5e-3 * G0] * 3, "tau": [15.0] * 3 + [1.0] * 3,
         "density": [0.0015 * D] * 3 + [0.00027 * G0] * 3}
K_X = 20 * D / 3600 / 60  # rad/s/sqrt(s)
B_Y = 10.8 * D / 3600  # rad/s
SCENARIOS = ("paper", "white", "rrw-x", "flicker-y")


def truth(scenario: str, c: int) -> dict[str, float]:
    """True value of every reported term of channel c (0 where absent), SI."""
    t = {name: 0.0 for name in REPORTED}
    t["random_walk"] = PAPER["density"][c] / math.sqrt(2.0)
    if scenario != "white":
        t["gm_sigma"], t["gm_tau"] = PAPER["sigma"][c], PAPER["tau"][c]
    if scenario == "rrw-x" and c == 0:
        t["rate_random_walk"] = K_X
    if scenario == "flicker-y" and c == 1:
        t["bias_instability"] = B_Y
    return t


def simulate(t: dict[str, float], fs: float, n: int, rng: np.random.Generator) -> np.ndarray:
    from scipy.signal import lfilter

    y = rng.standard_normal(n) * t["random_walk"] * math.sqrt(fs)  # two-sided N^2: per-sample variance N^2 fs
    if t["gm_sigma"]:
        phi = math.exp(-1.0 / (fs * t["gm_tau"]))
        drive = rng.standard_normal(n) * t["gm_sigma"] * math.sqrt(1 - phi * phi)
        y += lfilter([1.0], [1.0, -phi], drive, zi=[phi * t["gm_sigma"] * rng.standard_normal()])[0]
    if t["rate_random_walk"]:
        y += np.cumsum(rng.standard_normal(n)) * t["rate_random_walk"] / math.sqrt(fs)
    if t["bias_instability"]:
        f = np.fft.rfftfreq(2 * n, 1.0 / fs)
        f[0] = f[1]
        amplitude = np.sqrt(t["bias_instability"] ** 2 / (2 * np.pi * f) * fs * n)
        y += np.fft.irfft(amplitude * (rng.standard_normal(len(f)) + 1j * rng.standard_normal(len(f))))[:n]
    return y


def one(job: tuple[str, int, float, float]) -> list[dict]:
    from analysis.allan import overlapping_adev, with_edf
    from analysis.allan_covariance import expected_avar
    from analysis.noise_terms import fit_noise_terms, octave_taus, spectrum

    scenario, seed, fs, seconds = job
    rng = np.random.default_rng([seed, SCENARIOS.index(scenario)])
    n = int(seconds * fs)
    out = []
    for c in range(6):
        t = truth(scenario, c)
        y = simulate(t, fs, n, rng)
        terms = fit_noise_terms(overlapping_adev(y, fs, taus_s=octave_taus(n, fs)), fs)
        shown = overlapping_adev(y, fs)
        shown = with_edf(shown, terms.edf(shown.taus_s, shown.n_terms, fs))
        coefficients = {"random_walk": t["random_walk"] ** 2, "rate_random_walk": t["rate_random_walk"] ** 2,
                        "bias_instability": t["bias_instability"] ** 2, "gauss_markov": t["gm_sigma"] ** 2}
        true_adev = np.sqrt(expected_avar(np.round(shown.taus_s * fs), spectrum(coefficients, t["gm_tau"] or None, fs)))
        out.append({"scenario": scenario, "channel": c, "truth": t,
                    "terms": {x.name: (x.status, x.value, x.sigma, x.upper) for x in terms.terms},
                    "bounds": ((shown.low <= true_adev) & (true_adev <= shown.high)).tolist()})
    return out


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=0, help="the first seed (new seeds give independent records)")
    parser.add_argument("--seconds", type=float, default=7200.0)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated subset of " + ", ".join(SCENARIOS))
    args = parser.parse_args()
    scenarios = tuple(args.scenarios.split(","))
    if not set(scenarios) <= set(SCENARIOS):
        parser.error(f"--scenarios: expected a subset of {', '.join(SCENARIOS)}")
    jobs = [(s, seed, args.rate, args.seconds) for s in scenarios for seed in range(args.first_seed, args.first_seed + args.seeds)]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = [r for batch in pool.map(one, jobs) for r in batch]
    print(f"{args.seeds} seeds (from {args.first_seed}) x {len(scenarios)} scenarios ({', '.join(scenarios)}), {args.seconds:g} s at {args.rate:g} Hz, six channels each\n")
    ok = True
    # the coverage of n estimates is itself uncertain: its binomial standard error is printed beside it
    # and the z-scores' mean and standard deviation (0 and 1 for a right sigma), a finer test of its width
    print(f"{'term':<18} {'estimated':>9} {'within 1 sigma':>15} {'within 2 sigma':>15} {'median |error|':>15} {'s.e. (1 sigma)':>15}"
          f" {'z mean':>7} {'z std':>6}")
    for name in ("random_walk", "gm_sigma", "gm_tau", "rate_random_walk", "bias_instability"):
        z, rel = [], []
        have = [r for r in rows if r["truth"][name] > 0]
        if not have:
            continue  # no scenario run has this term
        for r in have:
            status, value, sigma, _ = r["terms"][name]
            if status == "estimated":
                z.append((value - r["truth"][name]) / sigma)
                rel.append(abs(value / r["truth"][name] - 1))
        z = np.array(z)
        if not len(z):
            ok = False
            print(f"{name:<18} {0:>4} / {len(have):<4} (none estimated)")
            continue
        w1, w2 = np.mean(np.abs(z) < 1), np.mean(np.abs(z) < 2)
        ok &= abs(w1 - 0.683) <= 0.05 and abs(w2 - 0.954) <= 0.05
        print(f"{name:<18} {len(z):>4} / {len(have):<4} {100 * w1:14.1f}% {100 * w2:14.1f}% {100 * np.median(rel):14.2f}% "
              f"{100 * math.sqrt(0.683 * 0.317 / len(z)):14.1f}% {z.mean():7.2f} {z.std(ddof=1) if len(z) > 1 else math.nan:6.2f}")
    absent = [(r, name) for r in rows for name in REPORTED if r["truth"][name] == 0 and name != "gm_tau"]
    spurious = [(r, name) for r, name in absent if r["terms"][name][0] == "estimated"]
    confident = [(r, name) for r, name in spurious if r["terms"][name][1] > 2 * r["terms"][name][2]]
    rate = len(confident) / max(len(absent), 1)
    ok &= rate <= 0.05
    print(f"\nterms absent from the data: {len(absent)}; estimated {len(spurious)}, of which above 2 sigma "
          f"{len(confident)} ({100 * rate:.1f} %, target <= 5 %)")
    for scenario, name, axis in (("rrw-x", "rate_random_walk", 0), ("flicker-y", "bias_instability", 1)):
        if scenario not in scenarios:
            continue
        on = [r for r in rows if r["scenario"] == scenario and r["channel"] == axis]
        found = sum(r["terms"][name][0] == "estimated" for r in on)
        bound = sum(r["terms"][name][0] != "estimated" and (r["terms"][name][3] or 0) >= r["truth"][name] for r in on)
        elsewhere = sum(r["terms"][name][0] == "estimated" and r["terms"][name][1] > 2 * r["terms"][name][2]
                        for r in rows if r["scenario"] == scenario and r["channel"] != axis)
        ok &= elsewhere <= 0.05 * 5 * len(on)
        print(f"{scenario}: {name} found on {CHANNELS[axis]} in {found} of {len(on)} (not found, bound holding truth: "
              f"{bound}); above 2 sigma on another channel: {elsewhere} of {5 * len(on)}")
    cover = np.mean([b for r in rows for b in r["bounds"]])
    ok &= abs(cover - 0.683) <= 0.05
    print(f"\nAllan deviation 68.3 % bounds holding the true deviation: {100 * cover:.1f} % of "
          f"{sum(len(r['bounds']) for r in rows)} (channel x tau)")
    print("all targets met" if ok else "targets missed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
