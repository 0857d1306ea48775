"""One-sided two-sample tests for the study report (pure: numbers in, a result out).

The report asks "did the treatment group improve more than the control group?". With scipy
installed (the `study` extra; `make test` installs it) this is Welch's t-test (unequal variances),
one-sided, `scipy.stats.ttest_ind(a, b, equal_var=False, alternative="greater")`. Without scipy the
p-value comes from a permutation test instead: the group labels are shuffled `PERMUTATIONS` times
(seeded, so a report is reproducible) and p = (shuffles whose mean difference is at least the
observed one + 1) / (shuffles + 1) — exact in distribution-free terms, needing no t table. The
statistic reported is Welch's t either way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PERMUTATIONS = 20_000


@dataclass(frozen=True)
class TestResult:
    statistic: float  # Welch's t (NaN when a group has fewer than 2 values or no spread)
    p: float  # one-sided: the alternative is mean(a) > mean(b)
    df: float  # Welch-Satterthwaite degrees of freedom
    method: str  # "welch_t" (scipy) or "permutation"
    n_a: int
    n_b: int
    mean_a: float
    mean_b: float
    alternative: str = "greater"  # "greater": one-sided mean(a) > mean(b); "two-sided": paired, any way

    @property
    def significant(self) -> bool:
        return math.isfinite(self.p) and self.p < 0.05


def welch_t(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """(t, df) of Welch's two-sample t for mean(a) - mean(b)."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if len(x) < 2 or len(y) < 2:
        return math.nan, math.nan
    va, vb = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    if va + vb == 0:
        return math.nan, math.nan
    t = (x.mean() - y.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (len(x) - 1) + vb**2 / (len(y) - 1))
    return float(t), float(df)


def permutation_p(a: Sequence[float], b: Sequence[float], seed: int = 0, n: int = PERMUTATIONS) -> float:
    """One-sided permutation p-value for mean(a) - mean(b) > 0."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if len(x) == 0 or len(y) == 0:
        return math.nan
    pooled = np.concatenate([x, y])
    observed = x.mean() - y.mean()
    rng = np.random.default_rng(seed)
    perms = rng.permuted(np.tile(pooled, (n, 1)), axis=1)
    diffs = perms[:, : len(x)].mean(axis=1) - perms[:, len(x) :].mean(axis=1)
    return float((np.count_nonzero(diffs >= observed - 1e-12) + 1) / (n + 1))


def greater(a: Sequence[float], b: Sequence[float], seed: int = 0, use_scipy: bool = True) -> TestResult:
    """Is mean(a) greater than mean(b)? Welch's one-sided t-test (scipy), else a permutation test."""
    t, df = welch_t(a, b)
    mean_a = float(np.mean(a)) if len(a) else math.nan
    mean_b = float(np.mean(b)) if len(b) else math.nan
    if not math.isfinite(t):
        return TestResult(t, math.nan, df, "none (too few values)", len(a), len(b), mean_a, mean_b)
    try:
        if not use_scipy:
            raise ImportError
        from scipy import stats  # type: ignore[import-untyped]  # no stubs; the result is read as floats
    except ImportError:
        return TestResult(t, permutation_p(a, b, seed), df, "permutation", len(a), len(b), mean_a, mean_b)
    res = stats.ttest_ind(np.asarray(a, float), np.asarray(b, float), equal_var=False, alternative="greater")
    return TestResult(float(res.statistic), float(res.pvalue), df, "welch_t", len(a), len(b), mean_a, mean_b)


def paired_t(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """(t, df) of the paired t for mean(a - b): the same participants with two devices."""
    d = np.asarray(a, float) - np.asarray(b, float)
    if len(d) < 2 or d.std(ddof=1) == 0:
        return math.nan, math.nan
    return float(d.mean() / (d.std(ddof=1) / math.sqrt(len(d)))), float(len(d) - 1)


def sign_flip_p(a: Sequence[float], b: Sequence[float], seed: int = 0, n: int = PERMUTATIONS) -> float:
    """Two-sided permutation p-value of the paired differences: each participant's sign flipped."""
    d = np.asarray(a, float) - np.asarray(b, float)
    if len(d) == 0:
        return math.nan
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(n, len(d)))
    means = np.abs((signs * d).mean(axis=1))
    return float((np.count_nonzero(means >= abs(d.mean()) - 1e-12) + 1) / (n + 1))


def paired(a: Sequence[float], b: Sequence[float], seed: int = 0, use_scipy: bool = True) -> TestResult:
    """Do the same participants differ between two devices? `a[i]` and `b[i]` are participant i's
    values. Two-sided: the paired t-test (`scipy.stats.ttest_rel`), else a sign-flip permutation test.
    Within participants, so a participant's skill cancels out."""
    if len(a) != len(b):
        raise ValueError(f"paired samples differ in length: {len(a)} and {len(b)}")
    t, df = paired_t(a, b)
    mean_a = float(np.mean(a)) if len(a) else math.nan
    mean_b = float(np.mean(b)) if len(b) else math.nan
    n = len(a)
    if not math.isfinite(t):
        return TestResult(t, math.nan, df, "none (too few values)", n, n, mean_a, mean_b, "two-sided")
    try:
        if not use_scipy:
            raise ImportError
        from scipy import stats
    except ImportError:
        return TestResult(t, sign_flip_p(a, b, seed), df, "sign_flip", n, n, mean_a, mean_b, "two-sided")
    res = stats.ttest_rel(np.asarray(a, float), np.asarray(b, float))
    t, p = float(res.statistic), float(res.pvalue)
    return TestResult(t, p, df, "paired_t", n, n, mean_a, mean_b, "two-sided")
