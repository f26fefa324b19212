"""Interval maths and the rate comparison, against textbook values and scipy's own implementations."""

import math

import numpy as np
import pytest
from scipy import stats

from mammoth.evaluation.stats import (
    FAILS,
    HOLDS,
    UNDECIDED,
    compare_rates,
    poisson_interval,
    rate_verdict,
    wilson_interval,
)


@pytest.mark.parametrize("k, lo, hi", [
    (0, 0.0, 3.6889), (1, 0.02532, 5.5716), (2, 0.24217, 7.2247), (5, 1.6235, 11.668), (10, 4.7954, 18.390),
])
def test_garwood_interval_matches_the_tables(k, lo, hi):
    # exact Poisson limits for one unit of exposure (e.g. Ulm 1990; Garwood 1936)
    got = poisson_interval(k, 1.0)
    assert got == pytest.approx((lo, hi), rel=2e-4, abs=1e-9)


def test_poisson_interval_scales_with_minutes_and_brackets_the_rate():
    lo, hi = poisson_interval(6, 12.0)
    assert lo < 6 / 12.0 < hi
    assert (lo, hi) == pytest.approx(tuple(v / 12.0 for v in poisson_interval(6, 1.0)))
    assert all(math.isnan(v) for v in poisson_interval(3, 0.0))
    with pytest.raises(ValueError):
        poisson_interval(-1, 1.0)


@pytest.mark.parametrize("s, n", [(0, 10), (5, 10), (3, 7), (10, 10), (1, 24)])
def test_wilson_interval_matches_scipy(s, n):
    ref = stats.binomtest(s, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(s, n) == pytest.approx((ref.low, ref.high), abs=1e-9)


def test_wilson_textbook_value():
    # Newcombe (1998), example 81/263: 0.2553 to 0.3662
    assert wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_rate_comparison_exact_conditional_test():
    # 2 events in 10 min against 12 in 10 min: binomial(14, 0.5) lower tail
    c = compare_rates(2, 10.0, 12, 10.0)
    assert c.p_lower == pytest.approx(stats.binom.cdf(2, 14, 0.5))
    assert c.p_lower == pytest.approx(106 / 16384)
    assert c.ratio == pytest.approx(2 / 12)
    assert c.ratio_lo < c.ratio < c.ratio_hi < 1.0
    # unequal exposure enters through p0 = t1 / (t1 + t2): equal rates give a non-significant result
    c = compare_rates(3, 5.0, 6, 10.0)
    assert c.ratio == pytest.approx(1.0) and c.p_lower > 0.3 and c.p_higher > 0.3
    # symmetric: swapping the rows swaps the tails
    a, b = compare_rates(4, 12.0, 15, 12.0), compare_rates(15, 12.0, 4, 12.0)
    assert a.p_lower == pytest.approx(b.p_higher) and a.ratio_hi == pytest.approx(1 / b.ratio_lo)


def test_rate_ratio_interval_matches_the_exact_binomial_interval():
    c = compare_rates(7, 12.0, 20, 12.0)
    ci = stats.binomtest(7, 27).proportion_ci(confidence_level=0.95, method="exact")
    assert c.ratio_lo == pytest.approx(ci.low / (1 - ci.low)) and c.ratio_hi == pytest.approx(ci.high / (1 - ci.high))


def test_verdicts():
    assert rate_verdict(compare_rates(2, 12.0, 14, 12.0), "lower") == HOLDS
    assert rate_verdict(compare_rates(2, 12.0, 14, 12.0), "higher") == FAILS
    assert rate_verdict(compare_rates(5, 12.0, 7, 12.0), "lower") == UNDECIDED
    assert rate_verdict(compare_rates(0, 12.0, 0, 12.0), "lower") == UNDECIDED
    with pytest.raises(ValueError):
        rate_verdict(compare_rates(1, 1.0, 1, 1.0), "less")


def test_coverage_of_the_poisson_interval_is_at_least_nominal():
    rng = np.random.default_rng(0)
    rate, minutes = 0.8, 12.0
    ks = rng.poisson(rate * minutes, 2000)
    cover = np.mean([lo <= rate <= hi for lo, hi in (poisson_interval(k, minutes) for k in ks)])
    assert cover >= 0.95
