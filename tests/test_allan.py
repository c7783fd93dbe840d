"""Overlapping Allan deviation against allantools, Stable32 and a long-double reference, on both
paths: the numba kernel and the numpy fallback."""

import importlib.util
import math
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import allantools
import numpy as np
import pytest

from analysis import allan
from analysis.allan import edf_overlapping, averaging_factors, overlapping_adev

# shared/ lies beside the checkout (the project's brief; CI lays a copy there too)
REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "stable32-ocxo"


def test_agrees_with_allantools_on_several_channels(path):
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
def test_agrees_with_stable32_on_real_ocxo_data(path):
    f = np.loadtxt(REFERENCE / "ocxo_frequency.txt", comments="#")
    y = f / 1e7 - 1
    ref = np.loadtxt(REFERENCE / "oadev_octave.txt", comments="#")
    ours = overlapping_adev(y, 1.0, ref[:, 1])
    assert np.allclose(ours.taus_s, ref[:, 1])
    # Stable32 normalised by the mean rather than 1e7: agreement to ~1e-3 (README of the reference)
    assert np.max(np.abs(ours.adev / ref[:, 5] - 1)) < 1.5e-3
    assert np.array_equal(ours.n_terms, ref[:, 2].astype(int))


def test_large_bias_float32_input_matches_a_long_double_reference(path):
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
def test_confidence_intervals_match_stable32_with_its_noise_types(path):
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


# --- the two paths: the numba kernel (the extra `fast`) and the numpy fallback -------------------

@pytest.fixture(params=["numpy", "numba"])
def path(request, monkeypatch):
    """Each test with this fixture runs on both paths; the numba one at any size (no threshold)."""
    if request.param == "numba":
        pytest.importorskip("numba")
        monkeypatch.delenv(allan.NO_NUMBA, raising=False)
        monkeypatch.setattr(allan, "NUMBA_MIN_SAMPLES", 0)
        assert allan._kernels(10) is not None
    else:
        monkeypatch.setenv(allan.NO_NUMBA, "1")
        assert allan._kernels(10**9) is None
    return request.param


def both_paths(fn, monkeypatch):
    """``fn()`` on the numpy path, then on the numba path (at any size)."""
    pytest.importorskip("numba")
    with monkeypatch.context() as mp:
        mp.setenv(allan.NO_NUMBA, "1")
        plain = fn()
    with monkeypatch.context() as mp:
        mp.delenv(allan.NO_NUMBA, raising=False)
        mp.setattr(allan, "NUMBA_MIN_SAMPLES", 0)
        fast = fn()
    return plain, fast


def mixed_noise(n, channels=1, seed=3):
    """White noise, a rate random walk and a random run (its integral) with an offset: noise types
    that take the identification to its first and second differences."""
    rng = np.random.default_rng(seed)
    white = rng.normal(0, 1e-2, (n, channels))
    walk = np.cumsum(rng.normal(0, 1e-4, (n, channels)), axis=0)
    run = np.cumsum(np.cumsum(rng.normal(0, 1e-7, (n, channels)), axis=0), axis=0)
    return white + walk + run + 0.7


def long_double_adev(y, m):
    x = np.concatenate([[0], np.cumsum(np.asarray(y, dtype=np.longdouble))])
    d = x[2 * m:] - 2 * x[m:len(x) - m] + x[: len(x) - 2 * m]
    return math.sqrt(float(np.sum(d * d)) / (2.0 * m * m * len(d)))


@pytest.mark.parametrize("group_m, block", [(allan.GROUP_M, allan.BLOCK), (40, 16), (0, 7)])
def test_both_paths_agree_with_allantools_at_every_tau(path, monkeypatch, group_m, block):
    monkeypatch.setattr(allan, "GROUP_M", group_m)  # taus grouped in one pass and taus of their own
    monkeypatch.setattr(allan, "BLOCK", block)  # and blocks that end mid-series
    n, fs = 30_001, 10.0
    data = mixed_noise(n, 2)
    ours = overlapping_adev(data, fs)  # the default taus: 1 to (n - 1) // 2
    assert ours.taus_s[-1] * fs == (n - 1) // 2 and ours.n_terms[-1] == 2
    for c in range(2):
        t2, ad, _, ns = allantools.oadev(data[:, c], rate=fs, data_type="freq", taus=ours.taus_s)
        assert np.allclose(t2, ours.taus_s)
        assert np.max(np.abs(ours.adev[:, c] / ad - 1)) < 1e-9
        assert np.array_equal(ns.astype(int), ours.n_terms)


def test_the_paths_give_the_same_result(monkeypatch):
    data = mixed_noise(50_000, 3, seed=4).astype(np.float32)  # float32 as recorded
    taus = np.array([1, 2, 3, 7, 64, 100, 999, 4096, 12_345, 24_999]) / 100.0
    for alpha in (None, 0, [-2, -1, 0, 0, -1, -2, 0, -1, -2, 0]):
        plain, fast = both_paths(lambda: overlapping_adev(data, 100.0, taus, alpha=alpha), monkeypatch)
        for field in ("adev", "low", "high"):
            assert np.max(np.abs(getattr(fast, field) / getattr(plain, field) - 1)) < 1e-9, field
        for field in ("taus_s", "edf", "alpha", "n_terms"):
            assert np.array_equal(getattr(fast, field), getattr(plain, field)), field
    assert set(np.unique(plain.alpha)) <= {-2.0, -1.0, 0.0}
    again = allan.with_edf(fast, fast.edf)  # the bounds of all taus at once: the same values
    assert np.array_equal(again.low, fast.low) and np.array_equal(again.high, fast.high)


def test_the_noise_identification_kernel_matches_numpy():
    pytest.importorskip("numba")
    kernels = allan._compiled()
    rng = np.random.default_rng(6)
    white = rng.normal(size=20_000)
    series = {"white": white, "walk": np.cumsum(white), "run": np.cumsum(np.cumsum(white)), "constant": np.full(20_000, 2.0)}
    for name, y in series.items():
        x = allan._integrated(y)
        for m in (1, 2, 3, 50, 600):
            blocks = (len(x) - 1) // m
            z = np.diff(x[: blocks * m + 1 : m]) / m
            for d in range(3):
                z = z - z.mean()
                r1 = float(np.dot(z[:-1], z[1:]) / np.dot(z, z)) if np.any(z) else 0.0
                assert kernels.lag1(x[: blocks * m + 1 : m], d) == pytest.approx(r1, abs=1e-9), (name, m, d)
                z = np.diff(z)


def test_the_kernel_shared_among_threads_and_in_any_order(monkeypatch):
    pytest.importorskip("numba")
    kernels = allan._compiled()
    x = allan._integrated(mixed_noise(20_000)[:, 0])
    m = np.array([9_999, 1, 5_000, 2, 3, 700, 64, 65])  # not ascending
    plain = np.array([allan._avar(x, int(mk), np.empty(allan.CHUNK)) * 2.0 * mk * mk * (len(x) - 2 * mk) for mk in m])
    monkeypatch.setattr(allan, "GROUP_M", 100)
    monkeypatch.setattr(allan, "BLOCK", 333)
    for threads in (1, 2, 3):
        with ThreadPoolExecutor(threads) as pool:
            sums = allan._sum_squares(kernels, x, m, pool, threads)
        assert np.max(np.abs(sums / plain - 1)) < 1e-9


@pytest.mark.parametrize("n", [3, 4, 5, 6, 65])
def test_tiny_series_and_the_longest_tau(path, n):
    y = mixed_noise(n, seed=n)[:, 0]
    r = overlapping_adev(y, 1.0)
    assert r.taus_s[-1] == (n - 1) // 2
    for k, m in enumerate(r.taus_s.astype(int)):
        assert r.adev[k] == pytest.approx(long_double_adev(y, m), rel=1e-9)
    _, ad, _, _ = allantools.oadev(y, rate=1.0, data_type="freq", taus=r.taus_s)
    assert np.max(np.abs(r.adev / ad - 1)) < 1e-9
    with pytest.raises(ValueError, match="too few"):
        overlapping_adev(y[:2], 1.0)


def test_nan_and_inf_input_are_refused_with_or_without_a_given_noise_type(path):
    """Before, NaN (or inf) gave NaN deviations where the noise type was given
    and "cannot convert float NaN to integer" where it was identified: now
    both are refused, naming the first such sample."""
    y = mixed_noise(5_000)[:, 0]
    for bad in (np.nan, np.inf):
        z = y.copy()
        z[100] = bad
        for alpha in (0, None):
            with pytest.raises(ValueError, match="1 sample.s. not finite, the first at index 100"):
                overlapping_adev(z, 10.0, alpha=alpha)


def test_the_numpy_path_is_chosen_when_asked_or_small(monkeypatch):
    monkeypatch.setenv(allan.NO_NUMBA, "1")
    assert allan._kernels(10**9) is None
    monkeypatch.setenv(allan.NO_NUMBA, "0")
    assert allan._kernels(allan.NUMBA_MIN_SAMPLES - 1) is None  # too small to pay for loading numba
    if importlib.util.find_spec("numba") is None:
        assert allan._kernels(10**9) is None  # no numba: the numpy path, silently
    else:
        assert allan._kernels(allan.NUMBA_MIN_SAMPLES) is not None


def test_without_numba_or_its_cache(monkeypatch):
    """No numba: the numpy path, silently. No writable cache directory (numba's "no locator"
    error): the kernels compile in every process, so only the longest series take them."""
    allan._compiled.cache_clear()
    monkeypatch.setattr(allan, "NUMBA_MIN_SAMPLES", 0)
    try:
        with monkeypatch.context() as mp:
            mp.setitem(sys.modules, "numba", None)  # import numba raises ImportError
            assert allan._kernels(10**9) is None
            r = overlapping_adev(mixed_noise(2_000)[:, 0], 1.0)
            assert np.all(np.isfinite(r.adev))
        allan._compiled.cache_clear()
        numba = pytest.importorskip("numba")
        real = numba.njit

        def njit(*args, cache=False, **options):
            if cache:
                raise RuntimeError("cannot cache function '_sum_squares_kernel': no locator available for file 'allan.py'")
            return real(*args, **options)

        monkeypatch.setattr(numba, "njit", njit)
        assert allan._compiled().cached is False
        assert allan._kernels(allan.NUMBA_MIN_SAMPLES_UNCACHED - 1) is None
        assert allan._kernels(allan.NUMBA_MIN_SAMPLES_UNCACHED) is not None
    finally:
        allan._compiled.cache_clear()


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_samples_that_are_not_finite_are_refused_by_name(bad):
    y = np.random.default_rng(1).normal(size=(10_000, 2))
    y[[100, 2000], 1] = bad
    with pytest.raises(ValueError, match="2 sample.s. not finite, the first at index 100"):
        overlapping_adev(y, 100.0)


def test_a_run_channel_that_is_not_finite_is_refused_by_name():
    from bench.noise import analyse_channels
    from bench.runstore import RunFileError

    data = np.random.default_rng(2).normal(size=(20_000, 6))
    data[7, 4] = np.nan
    with pytest.raises(RunFileError, match=r"accel_y of imu1 over 0: static holds 1 value\(s\) that are not finite .* sample 7"):
        analyse_channels("imu1", "0: static", 100.0, len(data), lambda c: data[:, c].copy(), lambda c, y: y - y.mean())
