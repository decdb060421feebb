"""How sure each number is: bootstrap intervals over queries, and paired tests between two methods.

Every metric of a pair is a mean over its queries (Recall@N) or a function of their top-1 decisions (AP), so
resampling the queries with replacement gives its sampling distribution. All resamples are drawn at once
(a B x M index matrix, fixed seed), so 1000 resamples of 1420 queries cost well under a second.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RESAMPLES = 1000
SEED = 0


@dataclass(frozen=True)
class Interval:
    """A point estimate and its percentile bootstrap interval (`level`, e.g. 0.95)."""

    value: float
    low: float
    high: float
    level: float = 0.95

    def __contains__(self, x: float) -> bool:
        return self.low <= x <= self.high

    def __str__(self) -> str:
        return f"{self.value:.3f} [{self.low:.3f}, {self.high:.3f}]"


def resample_indices(n: int, resamples: int = RESAMPLES, seed: int = SEED) -> np.ndarray:
    """(resamples, n) query indices drawn with replacement; the same seed gives the same draws, so two
    methods scored on the same queries are resampled alike (a paired bootstrap)."""
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def _interval(value: float, samples: np.ndarray, level: float) -> Interval:
    lo, hi = np.percentile(samples, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return Interval(float(value), float(lo), float(hi), level)


def mean_interval(per_query: np.ndarray, level: float = 0.95, idx: np.ndarray | None = None) -> Interval:
    """The mean of a per-query value (e.g. 1 if a correct match is in the top N: Recall@N) and its interval."""
    x = np.asarray(per_query, dtype=np.float64)
    if len(x) == 0:
        return Interval(float("nan"), float("nan"), float("nan"), level)
    idx = resample_indices(len(x)) if idx is None else idx
    return _interval(x.mean(), x[idx].mean(axis=1), level)


def average_precision(correct: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Average precision of the decisions in each row (rows: resamples), as scikit-learn's
    average_precision_score computes it: decisions with equal scores form one threshold. 0 for a row with no
    correct decision. `correct` and `scores` are (B, M) or (M,)."""
    c = np.atleast_2d(np.asarray(correct, dtype=np.float64))
    s = np.atleast_2d(np.asarray(scores, dtype=np.float64))
    order = np.argsort(-s, axis=1, kind="stable")
    c, s = np.take_along_axis(c, order, 1), np.take_along_axis(s, order, 1)
    tp = np.cumsum(c, axis=1)
    rank = np.arange(1, c.shape[1] + 1)
    end = np.ones_like(c, dtype=bool)  # the last decision of each group of equal scores
    end[:, :-1] = s[:, 1:] != s[:, :-1]
    tp_end = np.where(end, tp, 0.0)
    before = np.zeros_like(tp_end)
    before[:, 1:] = np.maximum.accumulate(tp_end, axis=1)[:, :-1]  # tp at the previous threshold
    total = tp[:, -1]
    gain = np.where(end, (tp - before) * (tp / rank), 0.0).sum(axis=1)
    ap = np.divide(gain, total, out=np.zeros_like(total), where=total > 0)
    return ap if np.ndim(correct) > 1 else ap[:1]


def ap_interval(correct: np.ndarray, scores: np.ndarray, level: float = 0.95, idx: np.ndarray | None = None) -> Interval:
    """AP of the top-1 decisions (correct?, cosine similarity per query) and its bootstrap interval."""
    correct, scores = np.asarray(correct, bool), np.asarray(scores, np.float64)
    idx = resample_indices(len(correct)) if idx is None else idx
    return _interval(average_precision(correct, scores)[0], average_precision(correct[idx], scores[idx]), level)


def seed_mean_interval(per_query: np.ndarray, level: float = 0.95, idx: np.ndarray | None = None) -> Interval:
    """The mean over seeds of a per-query mean (rows: seeds, columns: the same queries) and its interval:
    the queries are resampled alike for every seed, so the interval is that of the seeds' average."""
    x = np.atleast_2d(np.asarray(per_query, dtype=np.float64))
    return mean_interval(x.mean(axis=0), level, idx)


def seed_mean_ap_interval(correct: np.ndarray, scores: np.ndarray, level: float = 0.95, idx: np.ndarray | None = None) -> Interval:
    """The mean over seeds of AP (rows: seeds' top-1 decisions on the same queries) and its interval, each
    resample drawing the same queries for every seed."""
    c, s = np.atleast_2d(np.asarray(correct, bool)), np.atleast_2d(np.asarray(scores, np.float64))
    idx = resample_indices(c.shape[1]) if idx is None else idx
    value = np.mean([average_precision(ci, si)[0] for ci, si in zip(c, s)])
    samples = np.mean([average_precision(ci[idx], si[idx]) for ci, si in zip(c, s)], axis=0)
    return _interval(value, samples, level)


@dataclass(frozen=True)
class Comparison:
    """Method A against method B on the same queries."""

    a_only: int  # queries A gets right at top 1 and B does not
    b_only: int
    mcnemar_p: float  # exact (binomial) McNemar test of R@1
    ap_difference: Interval  # AP(A) - AP(B), paired bootstrap
    ap_p: float  # two-sided bootstrap p-value of AP(A) = AP(B)


def mcnemar_exact(a_correct: np.ndarray, b_correct: np.ndarray) -> tuple[int, int, float]:
    """The exact McNemar test of two methods' per-query top-1 correctness: (A-only, B-only, two-sided p).
    Only discordant queries count; under the null each is A's with probability 1/2."""
    from scipy.stats import binom  # here: scipy.stats takes over half a second to import

    a, b = np.asarray(a_correct, bool), np.asarray(b_correct, bool)
    n01, n10 = int((a & ~b).sum()), int((~a & b).sum())
    n = n01 + n10
    p = 1.0 if n == 0 else min(1.0, 2.0 * float(binom.cdf(min(n01, n10), n, 0.5)))
    return n01, n10, p


def compare(a_correct, a_scores, b_correct, b_scores, level: float = 0.95) -> Comparison:
    """McNemar on R@1 and a paired bootstrap of the AP difference (both methods resampled alike)."""
    a_correct, b_correct = np.asarray(a_correct, bool), np.asarray(b_correct, bool)
    a_scores, b_scores = np.asarray(a_scores, np.float64), np.asarray(b_scores, np.float64)
    if len(a_correct) != len(b_correct):
        raise ValueError(f"paired comparison needs the same queries: {len(a_correct)} against {len(b_correct)}")
    n01, n10, p = mcnemar_exact(a_correct, b_correct)
    idx = resample_indices(len(a_correct))
    diff = average_precision(a_correct[idx], a_scores[idx]) - average_precision(b_correct[idx], b_scores[idx])
    point = average_precision(a_correct, a_scores)[0] - average_precision(b_correct, b_scores)[0]
    # two-sided: twice the smaller share of resampled differences on either side of 0, counted as (k + 1) / (B + 1)
    # (Davison & Hinkley) so that B resamples never claim p = 0: the smallest p they can show is 2 / (B + 1)
    k = min(int((diff <= 0).sum()), int((diff >= 0).sum()))
    ap_p = min(1.0, 2.0 * (k + 1) / (len(diff) + 1))
    return Comparison(n01, n10, p, _interval(point, diff, level), float(ap_p))
