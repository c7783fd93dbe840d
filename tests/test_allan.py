"""Overlapping Allan deviation against allantools, Stable32 and a long-double reference."""

import math
from pathlib import Path

import allantools
import numpy as np
import pytest

from analysis.allan import edf_overlapping, averaging_factors, overlapping_adev

# shared/ lies beside the checkout (the project's brief; CI lays a copy there too)
REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "stable32-ocxo"


def test_agrees_with_allantools_on_several_channels():
    rng = np.random.default_rng(0)
    n, fs = 200_000, 100.0
    white = rng.normal(0, 1e-2, (n, 2))
    walk = np.cumsum(rng.normal(0, 1e-5, (n, 2)), axis=0)
    data = white + walk + np.array([0.5, -3.0])
    taus = np.array([1, 2, 3, 10, 47, 300, 1000, 5000, 20000, 99_999]) / fs
    ours = overlapping_adev(data, fs, taus)
    assert np.allclose(ours.taus_s, taus)
    for c in range(2):
        t2, ad, _, ns = allantools.oadev(data[:, c], rate=fs, data_type="freq", taus=taus)
        assert np.allclose(t2, ours.taus_s)
        assert np.max(np.abs(ours.adev[:, c] / ad - 1)) < 1e-9
        assert np.array_equal(ns.astype(int), ours.n_terms)


def test_default_taus_are_log_spaced_and_valid():
    m = averaging_factors(1_000_000, 1000.0)
    assert m[0] == 1 and m[-1] == 499_999 and 80 <= len(m) <= 100
    assert np.all(np.diff(np.log(m)) > 0)
    with pytest.raises(ValueError, match="taus must lie between"):
        averaging_factors(1000, 10.0, [100.0])


@pytest.mark.skipif(not REFERENCE.exists(), reason=f"the Stable32 reference data is not at {REFERENCE}")
def test_agrees_with_stable32_on_real_ocxo_data():
    f = np.loadtxt(REFERENCE / "ocxo_frequency.txt", comments="#")
    y = f / 1e7 - 1
    ref = np.loadtxt(REFERENCE / "oadev_octave.txt", comments="#")
    ours = overlapping_adev(y, 1.0, ref[:, 1])
    assert np.allclose(ours.taus_s, ref[:, 1])
    # Stable32 normalised by the mean rather than 1e7: agreement to ~1e-3 (README of the reference)
    assert np.max(np.abs(ours.adev / ref[:, 5] - 1)) < 1.5e-3
    assert np.array_equal(ours.n_terms, ref[:, 2].astype(int))


def test_large_bias_float32_input_matches_a_long_double_reference():
    rng = np.random.default_rng(1)
    n = 10_000_000
    y = (math.radians(2.0) + rng.normal(0, 1e-3, n)).astype(np.float32)  # 2 deg/s bias, float32 as recorded
    m = np.array([1, 100, 10_000, 1_000_000])
    ours = overlapping_adev(y, 1000.0, m / 1000.0).adev
    x = np.concatenate([[0], np.cumsum(y.astype(np.longdouble))])
    for k, mk in enumerate(m):
        d = x[2 * mk:] - 2 * x[mk:-mk] + x[: -2 * mk]
        ref = math.sqrt(float(np.sum(d * d)) / (2.0 * mk * mk * len(d)))
        assert ours[k] == pytest.approx(ref, rel=1e-7)
    # what the integration in float32 would have given: wrong by orders of magnitude at long tau
    x32 = np.concatenate([[0], np.cumsum(y)]).astype(np.float64)
    mk = 1_000_000
    d = x32[2 * mk:] - 2 * x32[mk:-mk] + x32[: -2 * mk]
    naive = math.sqrt(float(np.sum(d * d)) / (2.0 * mk * mk * len(d)))
    assert naive > 10 * ours[-1]


@pytest.mark.skipif(not REFERENCE.exists(), reason=f"the Stable32 reference data is not at {REFERENCE}")
def test_confidence_intervals_match_stable32_with_its_noise_types():
    f = np.loadtxt(REFERENCE / "ocxo_frequency.txt", comments="#")
    ref = np.loadtxt(REFERENCE / "oadev_octave.txt", comments="#")
    ours = overlapping_adev(f / 1e7 - 1, 1.0, ref[:, 1], alpha=ref[:, 3].astype(int))
    # Greenhall's EDF, as Stable32's (relative bounds: Stable32 normalised by the mean, not 1e7)
    assert np.max(np.abs(ours.low / ours.adev / (ref[:, 4] / ref[:, 5]) - 1)) < 5e-4
    assert np.max(np.abs(ours.high / ours.adev / (ref[:, 6] / ref[:, 5]) - 1)) < 5e-4
    identified = overlapping_adev(f / 1e7 - 1, 1.0, ref[:, 1], alpha_range=(-2, 2))  # an oscillator: phase types too
    assert np.mean(identified.alpha == ref[:, 3]) >= 0.6  # noise identification mostly agrees with Stable32's


def test_white_noise_is_identified_and_its_interval_covers_truth():
    rng = np.random.default_rng(5)
    sigma, fs = 0.01, 100.0
    hits, wide = [], []
    for _ in range(40):
        r = overlapping_adev(rng.normal(0, sigma, 20_000), fs, np.array([0.01, 0.1, 1.0, 10.0]))
        truth = sigma / np.sqrt(r.taus_s * fs)  # white rate noise: sigma / sqrt(m)
        hits.append((r.low[:3] <= truth[:3]) & (truth[:3] <= r.high[:3]))
        wide.append(r.low[3] <= truth[3] <= r.high[3])
        assert np.all(r.alpha[:3] == 0)
        # 20 blocks at 10 s: too few to identify; the rate-data type with the widest bounds, not one carried over
        assert r.edf[3] == min(edf_overlapping(20_001, 1000, a) for a in (0, -1, -2)) < edf_overlapping(20_001, 1000, 0)
    assert np.mean(hits) == pytest.approx(0.683, abs=0.08)
    assert np.mean(wide) >= 0.683


def test_identified_noise_types_are_those_of_rate_data():
    """Short-tau white phase noise in rate data would be alpha +2; rate data types stop at 0
    unless asked for the oscillator types."""
    x = np.random.default_rng(2).standard_normal(50_001)
    r = overlapping_adev(np.diff(x), 1.0, np.array([1.0, 2.0, 4.0]))
    assert np.all(r.alpha == 0)
    assert np.all(overlapping_adev(np.diff(x), 1.0, np.array([1.0, 2.0, 4.0]), alpha_range=(-2, 2)).alpha == 2)
