"""Statistics shared by every layer: the Wilson interval of a success rate, the paired
comparison of two agents on the same initial states, and the comparison of two recipes over
their training seeds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import binomtest, bootstrap, ttest_ind


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (scipy's ``binomtest``)."""
    if n <= 0:
        return (float("nan"), float("nan"))
    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence,
                                                          method="wilson")
    return float(ci.low), float(ci.high)


@dataclass(frozen=True)
class PairedDifference:
    """B minus A over the same states: each state's success rate under A and under B (1 or
    0 for one episode each; a mean over training seeds otherwise)."""

    n: int  # paired states
    a: float  # mean success of A over them
    b: float
    diff: float  # b - a
    ci_low: float  # 95% paired bootstrap interval of diff (over states)
    ci_high: float
    b_better: int  # states where B did better
    a_better: int
    p_value: float  # two-sided sign test over the states that differ (exact McNemar when
    # each state has one episode per side)


def paired_difference(a, b, confidence: float = 0.95, resamples: int = 10_000,
                      seed: int = 0) -> PairedDifference:
    """The paired comparison of per-state success rates ``a`` and ``b`` (same order).

    The interval is scipy's bootstrap over states (percentile method, seeded, so the same
    records give the same numbers); the p-value scipy's exact binomial test on the states
    where one side did better."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1 or not len(a):
        raise ValueError(f"need two equal-length, non-empty sequences of per-state success "
                         f"rates, got shapes {a.shape} and {b.shape}")
    d = b - a
    b_better, a_better = int((d > 0).sum()), int((d < 0).sum())
    if np.all(d == d[0]):  # the bootstrap of a constant is that constant
        low = high = float(d[0])
    else:
        ci = bootstrap((d,), np.mean, confidence_level=confidence, n_resamples=resamples,
                       method="percentile", random_state=np.random.default_rng(seed)
                       ).confidence_interval
        low, high = float(ci.low), float(ci.high)
    p = binomtest(b_better, b_better + a_better).pvalue if b_better + a_better else 1.0
    return PairedDifference(len(d), float(a.mean()), float(b.mean()), float(d.mean()),
                            low, high, b_better, a_better, float(p))


@dataclass(frozen=True)
class SeedDifference:
    """B minus A over training seeds: one success rate per seed and side (on the states both
    sides ran), so the interval holds the spread between trainings, which a per-state
    interval of the seed means does not."""

    seeds_a: int
    seeds_b: int
    diff: float  # mean over B's seeds - mean over A's
    ci_low: float  # Welch's t interval
    ci_high: float
    p_value: float  # Welch's two-sided t-test


def seed_difference(a, b, confidence: float = 0.95) -> SeedDifference:
    """Welch's t-test (scipy) of per-seed success rates ``b`` against ``a``. The seeds of
    two recipes are independent trainings, so they are not paired."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.ndim != 1 or b.ndim != 1 or min(len(a), len(b)) < 2:
        raise ValueError(f"need at least two training seeds per side, got {a.size} and "
                         f"{b.size}")
    t = ttest_ind(b, a, equal_var=False)
    ci = t.confidence_interval(confidence)
    return SeedDifference(len(a), len(b), float(b.mean() - a.mean()), float(ci.low),
                          float(ci.high), float(t.pvalue))
