"""Process capability and control charts (analysis/spc.py) against truth:
Monte Carlo coverage of the Cp and Cpk intervals, each run rule on a
sequence made to break it (and not on one made not to), false-alarm rates
on in-control data, and a drift caught."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.spc import RULES, capability, individuals_chart, run_rules


@pytest.mark.parametrize("n", [15, 50, 200])
def test_cp_and_cpk_intervals_cover_the_true_indices_95_percent_of_the_time(n):
    rng = np.random.default_rng(n)
    low, high, mu, sigma = -3.0, 5.0, 0.4, 1.0
    true_cp, true_cpk = (high - low) / (6 * sigma), min(high - mu, mu - low) / (3 * sigma)
    trials = 4000
    cp_in = cpk_in = 0
    for _ in range(trials):
        c = capability(rng.normal(mu, sigma, n), low, high)
        cp_in += c.cp_interval[0] <= true_cp <= c.cp_interval[1]
        cpk_in += c.cpk_interval[0] <= true_cpk <= c.cpk_interval[1]
    se = np.sqrt(0.95 * 0.05 / trials)
    assert abs(cp_in / trials - 0.95) < 4 * se  # exact interval
    assert abs(cpk_in / trials - 0.95) < 0.015 + 4 * se  # Bissell's approximation: within 1.5 points at n >= 15


def test_capability_is_the_textbook_number_and_refuses_what_it_cannot_estimate():
    x = np.array([9.8, 10.1, 10.0, 9.9, 10.2, 10.0, 10.1, 9.9, 10.0, 10.0])
    c = capability(x, 9.4, 10.9)
    s = x.std(ddof=1)
    assert c.cp == pytest.approx(1.5 / (6 * s)) and c.cpk == pytest.approx((10.0 - 9.4) / (3 * s))
    one_sided = capability(x, None, 10.9)
    assert one_sided.cp is None and one_sided.cpk == pytest.approx((10.9 - 10.0) / (3 * s))
    assert capability(x[:9], 9.4, 10.9).cpk is None  # too few units
    assert capability(np.full(20, 10.0), 9.4, 10.9).cpk is None  # no spread: no index, never infinity
    assert capability(np.full(12, 0.1), -1.0, 1.0).cpk is None  # its "std" is 1.4e-17, the mean's rounding
    assert capability(np.r_[np.full(10, 0.1), 1e308], -1.0, 1.0).cpk is None  # an overflowing spread is none either
    assert individuals_chart(np.full(12, 0.1)) is None
    assert capability(x, None, None).cpk is None
    assert capability(np.r_[x, np.nan], 9.4, 10.9).n == 10  # a missing value is not a unit


def _fired(x, centre=0.0, sigma=1.0):
    return {rule: found for rule, found in run_rules(np.asarray(x, float), centre, sigma).items() if found}


@pytest.mark.parametrize("rule, x, at", [
    (1, [0.1, -0.2, 3.5, 0.0], 2),
    (2, [0.5] * 9, 8),
    (3, [-1.2, -0.8, -0.4, 0.0, 0.4, 0.8], 5),
    (4, [0.3, -0.3] * 7, 13),
    (5, [2.5, 0.0, 2.2], 2),
    (6, [1.5, 0.0, 1.2, 1.3, 1.1], 4),
    (7, [0.2, -0.2] * 7 + [0.1], 14),
    (8, [1.5, -1.5] * 4, 7),
])
def test_each_rule_fires_where_its_pattern_completes(rule, x, at):
    fired = _fired(x)
    assert at in fired[rule]
    assert min(fired[rule]) == at  # and not before the pattern is complete


def test_patterns_one_point_short_do_not_fire():
    assert 2 not in _fired([0.5] * 8)
    assert 3 not in _fired([-1.0, -0.6, -0.2, 0.2, 0.6])
    assert 4 not in _fired([0.3, -0.3] * 6 + [0.3])
    assert 5 not in _fired([2.5, 0.0, -2.2])  # beyond 2 sigma, but on opposite sides
    assert 7 not in _fired([0.2, -0.2] * 7)
    assert 8 not in _fired([1.5] * 8)  # one-sided: rule 8 needs both sides


def test_in_control_data_raise_the_textbook_false_alarm_rate():
    rng = np.random.default_rng(7)
    n, beyond = 200_000, 0
    x = rng.normal(0.0, 1.0, n)
    chart = individuals_chart(x)
    assert chart.sigma == pytest.approx(1.0, rel=0.01)  # MRbar / d2 estimates sigma
    beyond = sum(1 for i in chart.signals.get(1, ()) if abs(x[i] - chart.centre) > 3 * chart.sigma)
    assert beyond / n == pytest.approx(0.0027, rel=0.1)  # P(|Z| > 3)
    assert len(chart.signals.get(2, ())) / n < 0.01  # nine on one side: (1/2)^8 per point, about 0.4 %


def test_a_drift_of_one_sigma_over_forty_units_is_caught_and_limits_come_from_the_baseline():
    rng = np.random.default_rng(3)
    x = np.r_[rng.normal(0, 1, 60), rng.normal(0, 1, 40) + np.linspace(0, 3, 40)]
    chart = individuals_chart(x, baseline=60)
    assert chart.baseline == 60 and abs(chart.centre) < 0.5
    drift = [i for i in chart.signalled if i >= 60]
    assert len(drift) >= 10 and drift[0] <= 85  # flagged by the time it reaches 2 sigma
    assert len(chart.signalled) - len(drift) <= 3  # eight rules on 60 in-control points: a few false alarms at most
    assert individuals_chart([1.0, 1.0]) is None and individuals_chart([2.0, 2.0, 2.0]) is None


def test_every_rule_has_a_description():
    assert set(RULES) == set(range(1, 9)) and all(RULES.values())
