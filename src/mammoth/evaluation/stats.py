"""Interval maths and rate comparisons for closed-loop results.

* CR and UB are event counts over autonomous minutes: a Poisson rate. Its 95% interval is the exact
  (Garwood, 1936) one, ``[chi2(a/2, 2k) / 2, chi2(1 - a/2, 2k + 2) / 2] / minutes``, which never
  undercovers and gives a finite upper bound for zero events (3.69 events for k = 0).
* SR is a share of navigation runs: the Wilson score interval (well behaved at 0 and 1, unlike the Wald one).
* Two rates (two rows on the same worlds and minutes budget) are compared with the exact conditional test:
  given ``n = k1 + k2`` events, ``k1 ~ Binomial(n, t1 r1 / (t1 r1 + t2 r2))``, which under ``r1 = r2`` has
  ``p0 = t1 / (t1 + t2)``. The one-sided p-value for "rate 1 is lower" is ``P(X <= k1)``; the rate ratio's
  interval follows from the Clopper-Pearson interval of that binomial share. Pooling minutes across worlds
  assumes one rate per row; worlds that differ a lot (overdispersion) make the test optimistic, which the
  per-world figures in ``summary.json`` let a reader check, and :func:`dispersion_test` does (over worlds, or
  over repeated draws of data and training: ``mammoth-compare``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from scipy import stats

LEVEL = 0.95


def poisson_interval(events: int, exposure: float = 1.0, level: float = LEVEL) -> tuple[float, float]:
    """Exact (Garwood) interval of a Poisson rate: ``events`` over ``exposure`` (e.g. minutes).

    Returns (nan, nan) without exposure."""
    k = int(events)
    if k < 0:
        raise ValueError(f"event count must be >= 0, got {events}")
    if not exposure or exposure <= 0:
        return float("nan"), float("nan")
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(stats.chi2.ppf(a / 2, 2 * k)) / 2
    hi = float(stats.chi2.ppf(1 - a / 2, 2 * k + 2)) / 2
    return lo / exposure, hi / exposure


def wilson_interval(successes: int, trials: int, level: float = LEVEL) -> tuple[float, float]:
    """Wilson score interval of a binomial share (nan, nan for no trials)."""
    n, s = int(trials), int(successes)
    if n <= 0:
        return float("nan"), float("nan")
    if not 0 <= s <= n:
        raise ValueError(f"successes {s} outside [0, {n}]")
    z = float(stats.norm.ppf(1 - (1 - level) / 2))
    p = s / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class RateComparison:
    """Result of comparing rate 1 (``k1`` events in ``t1``) with rate 2 (``k2`` in ``t2``)."""

    k1: int
    t1: float
    k2: int
    t2: float
    rate1: float
    rate2: float
    ratio: float                 # rate1 / rate2 (inf when rate2 = 0 < rate1; nan when both are 0)
    ratio_lo: float
    ratio_hi: float
    p_lower: float               # one-sided exact p-value for "rate 1 < rate 2"
    p_higher: float              # one-sided exact p-value for "rate 1 > rate 2"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def compare_rates(k1: int, t1: float, k2: int, t2: float, level: float = LEVEL) -> RateComparison:
    """Exact conditional (binomial) comparison of two Poisson rates, with the rate ratio's interval."""
    if t1 <= 0 or t2 <= 0:
        raise ValueError(f"both exposures must be positive, got {t1} and {t2}")
    k1, k2 = int(k1), int(k2)
    n = k1 + k2
    p0 = t1 / (t1 + t2)
    r1, r2 = k1 / t1, k2 / t2
    if n == 0:
        return RateComparison(k1, t1, k2, t2, r1, r2, float("nan"), 0.0, float("inf"), 1.0, 1.0)
    p_lower = float(stats.binom.cdf(k1, n, p0))
    p_higher = float(stats.binom.sf(k1 - 1, n, p0))
    # Clopper-Pearson interval of the share p = t1 r1 / (t1 r1 + t2 r2), mapped to the ratio r1 / r2.
    a = 1.0 - level
    p_lo = 0.0 if k1 == 0 else float(stats.beta.ppf(a / 2, k1, n - k1 + 1))
    p_hi = 1.0 if k1 == n else float(stats.beta.ppf(1 - a / 2, k1 + 1, n - k1))

    def to_ratio(p: float) -> float:
        return float("inf") if p >= 1.0 else p / (1 - p) * t2 / t1

    ratio = float("inf") if k2 == 0 else r1 / r2
    return RateComparison(k1, t1, k2, t2, r1, r2, ratio, to_ratio(p_lo), to_ratio(p_hi), p_lower, p_higher)


@dataclass
class Dispersion:
    """Whether several Poisson counts (worlds of a cell, or draws of a row) share one rate."""

    chi2: float      # Pearson's statistic sum (k_i - e_i)^2 / e_i, e_i = t_i * sum(k) / sum(t)
    df: int          # groups - 1
    p: float         # chi-square tail: small means the groups differ by more than Poisson noise


def dispersion_test(counts: list[int], exposures: list[float]) -> Dispersion:
    """Pearson's chi-square test that ``counts[i]`` events over ``exposures[i]`` come from one Poisson rate
    (conditional on the total, a multinomial with shares ``t_i / sum(t)``). A small p says the groups differ
    by more than the pooled interval admits: then a pooled Poisson interval or test is optimistic. The
    chi-square tail is an approximation, fair once the expected counts are about 1 or more."""
    if len(counts) != len(exposures) or len(counts) < 2:
        raise ValueError(f"dispersion needs >= 2 groups with one exposure each, got {len(counts)} counts and "
                         f"{len(exposures)} exposures")
    if any(t <= 0 for t in exposures) or any(int(k) < 0 for k in counts):
        raise ValueError(f"counts must be >= 0 and exposures > 0, got {list(counts)} over {list(exposures)}")
    total, time = sum(int(k) for k in counts), float(sum(exposures))
    df = len(counts) - 1
    if total == 0:
        return Dispersion(0.0, df, 1.0)
    chi2 = sum((int(k) - t * total / time) ** 2 / (t * total / time) for k, t in zip(counts, exposures))
    return Dispersion(float(chi2), df, float(stats.chi2.sf(chi2, df)))


#: verdict words used in reports
HOLDS, FAILS, UNDECIDED = "holds", "does not hold", "undecided"


def rate_verdict(cmp: RateComparison, claim: str, level: float = LEVEL) -> str:
    """Verdict on ``claim`` ("lower": rate 1 < rate 2, or "higher") from a two-sided test at ``level``:
    the claim holds if its one-sided p-value is below ``(1 - level) / 2``, does not hold if the opposite
    one-sided p-value is, and is undecided otherwise (the data cannot tell the rates apart)."""
    if claim not in ("lower", "higher"):
        raise ValueError(f"claim must be 'lower' or 'higher', got {claim!r}")
    alpha = (1.0 - level) / 2
    p_for, p_against = (cmp.p_lower, cmp.p_higher) if claim == "lower" else (cmp.p_higher, cmp.p_lower)
    if p_for < alpha:
        return HOLDS
    if p_against < alpha:
        return FAILS
    return UNDECIDED
