"""How sure each number is: block-bootstrap intervals over queries (and seeds), and paired tests.

Every metric of a pair is a mean over its queries (Recall@N) or a function of their top-1 decisions (AP), so
resampling the queries gives its sampling distribution. Queries along a route or a journey are not
independent (a tunnel, a stretch of snow: neighbours succeed or fail together), so they are resampled in
contiguous blocks of their own order: arch's circular block bootstrap (Politis & Romano 1992), with the block
length of `block_length` (Politis & White 2004, floored at the ground-truth window). All resamples are drawn
once per pair (a B x M index matrix, fixed seed) and shared by every method of the pair, so two methods are
resampled alike (paired). A mean over several trained seeds resamples the seeds too (`seed_draws`).
"""
from __future__ import annotations

import math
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


def resample_indices(n: int, resamples: int = RESAMPLES, seed: int = SEED, block: int = 1) -> np.ndarray:
    """(resamples, n) query indices: drawn independently with replacement (`block` 1), or as arch's circular
    block bootstrap with blocks of `block` consecutive queries (wrapping round at the end). The same seed gives
    the same draws, so two methods scored on the same queries are resampled alike (a paired bootstrap)."""
    if block <= 1 or n <= 1:
        return np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    from arch.bootstrap import CircularBlockBootstrap  # here: arch imports statsmodels

    bs = CircularBlockBootstrap(min(block, n), np.arange(n), seed=seed)
    return np.stack([args[0] for args, _ in bs.bootstrap(resamples)])


@dataclass(frozen=True)
class BlockPlan:
    """How a pair's queries are resampled: the block length, why, and the shared index matrix."""

    block: int
    window: int  # the ground-truth window in queries (the floor of the block length)
    estimated: float  # arch's optimal circular block length, the largest over the methods' per-query correctness
    resamples: int = RESAMPLES
    seed: int = SEED

    @property
    def rule(self) -> str:
        return (f"circular block bootstrap, {self.resamples} resamples, blocks of {self.block} consecutive queries: "
                f"max(ground-truth window {self.window}, ceil of the Politis-White optimal length {self.estimated:.1f}, "
                f"the largest over the methods' per-query top-1 correctness)")

    def indices(self, n: int) -> np.ndarray:
        return resample_indices(n, self.resamples, self.seed, self.block)

    def as_dict(self) -> dict:
        return {"block": self.block, "window": self.window, "estimated": self.estimated,
                "resamples": self.resamples, "seed": self.seed, "rule": self.rule}

    @classmethod
    def of_dict(cls, d: dict | None) -> "BlockPlan":
        """The plan an evaluation saved; results saved before block bootstraps resampled queries one by one."""
        if not d:
            return cls(block=1, window=1, estimated=float("nan"))
        return cls(int(d["block"]), int(d["window"]), float(d["estimated"]), int(d["resamples"]), int(d["seed"]))


def optimal_block(x: np.ndarray) -> float:
    """arch's optimal circular block length (Politis & White 2004, with Patton, Politis & White's correction)
    of one per-query series; 1 for a constant or very short series, which has no dependence to estimate."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) < 11 or np.ptp(x) == 0:  # arch needs 11 queries at least
        return 1.0
    from arch.bootstrap import optimal_block_length

    value = float(optimal_block_length(x)["circular"].iloc[0])
    return value if math.isfinite(value) else 1.0


def block_length(per_query: list[np.ndarray], window: int) -> BlockPlan:
    """The block length for a pair: the largest optimal length over its methods' per-query correctness (every
    method must be resampled alike, so the most dependent one sets it), never shorter than `window` (the
    ground-truth window in queries: the database images one query counts as correct) nor longer than half
    the queries."""
    n = min((len(x) for x in per_query), default=0)
    estimated = max((optimal_block(x) for x in per_query), default=1.0)
    block = max(int(window), int(math.ceil(estimated)), 1)
    return BlockPlan(block=max(1, min(block, n // 2)) if n >= 2 else 1, window=int(window), estimated=estimated)


def seed_draws(seeds: int, resamples: int = RESAMPLES, seed: int = SEED) -> np.ndarray:
    """(resamples, seeds) seed indices drawn with replacement: the outer level of a mean over seeds."""
    return np.random.default_rng(seed + 1).integers(0, seeds, size=(resamples, seeds))


def interval(value: float, samples: np.ndarray, level: float) -> Interval:
    """`value` with the percentile interval of its resampled `samples`."""
    lo, hi = np.percentile(samples, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return Interval(float(value), float(lo), float(hi), level)


def mean_interval(per_query: np.ndarray, level: float = 0.95, idx: np.ndarray | None = None) -> Interval:
    """The mean of a per-query value (e.g. 1 if a correct match is in the top N: Recall@N) and its interval."""
    x = np.asarray(per_query, dtype=np.float64)
    if len(x) == 0:
        return Interval(float("nan"), float("nan"), float("nan"), level)
    idx = resample_indices(len(x)) if idx is None else idx
    return interval(x.mean(), x[idx].mean(axis=1), level)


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
    return interval(average_precision(correct, scores)[0], average_precision(correct[idx], scores[idx]), level)


def _over_seeds(per_seed: np.ndarray, draws: np.ndarray | None) -> np.ndarray:
    """(resamples,) means over seeds of per-seed resampled values (seeds, resamples): the seeds each resample
    drew (`draws`, two levels), or all of them (queries only)."""
    if draws is None:
        return per_seed.mean(axis=0)
    return per_seed[draws.T, np.arange(per_seed.shape[1])].mean(axis=0)


def seed_mean_interval(per_query: np.ndarray, level: float = 0.95, idx: np.ndarray | None = None,
                       draws: np.ndarray | None = None) -> Interval:
    """The mean over seeds of a per-query mean (rows: seeds, columns: the same queries) and its interval. Two
    levels with `draws` (seed_draws): each resample draws seeds with replacement and blocks of queries (the
    same for every seed); without, only the queries are resampled."""
    x = np.atleast_2d(np.asarray(per_query, dtype=np.float64))
    idx = resample_indices(x.shape[1]) if idx is None else idx
    return interval(x.mean(), _over_seeds(x[:, idx].mean(axis=2), draws), level)


def seed_mean_ap_interval(correct: np.ndarray, scores: np.ndarray, level: float = 0.95, idx: np.ndarray | None = None,
                          draws: np.ndarray | None = None) -> Interval:
    """The mean over seeds of AP (rows: seeds' top-1 decisions on the same queries) and its interval, each
    resample drawing the same queries for every seed (and, with `draws`, the seeds themselves)."""
    c, s = np.atleast_2d(np.asarray(correct, bool)), np.atleast_2d(np.asarray(scores, np.float64))
    idx = resample_indices(c.shape[1]) if idx is None else idx
    value = np.mean([average_precision(ci, si)[0] for ci, si in zip(c, s)])
    per_seed = np.stack([average_precision(ci[idx], si[idx]) for ci, si in zip(c, s)])
    return interval(value, _over_seeds(per_seed, draws), level)


@dataclass(frozen=True)
class Comparison:
    """Method A against method B on the same queries: paired (block) bootstrap differences, McNemar beside."""

    a_only: int  # queries A gets right at top 1 and B does not
    b_only: int
    mcnemar_p: float  # exact (binomial) McNemar test of R@1: assumes independent queries (secondary)
    ap_difference: Interval  # AP(A) - AP(B), paired bootstrap
    ap_p: float  # two-sided bootstrap p-value of AP(A) = AP(B)
    r1_difference: Interval | None = None  # R@1(A) - R@1(B), paired bootstrap
    r1_p: float = float("nan")  # two-sided bootstrap p-value of R@1(A) = R@1(B)


def mcnemar_exact(a_correct: np.ndarray, b_correct: np.ndarray) -> tuple[int, int, float]:
    """The exact McNemar test of two methods' per-query top-1 correctness: (A-only, B-only, two-sided p).
    Only discordant queries count; under the null each is A's with probability 1/2."""
    from scipy.stats import binom  # here: scipy.stats takes over half a second to import

    a, b = np.asarray(a_correct, bool), np.asarray(b_correct, bool)
    n01, n10 = int((a & ~b).sum()), int((~a & b).sum())
    n = n01 + n10
    p = 1.0 if n == 0 else min(1.0, 2.0 * float(binom.cdf(min(n01, n10), n, 0.5)))
    return n01, n10, p


def two_sided_p(diff: np.ndarray) -> float:
    """Twice the smaller share of resampled differences on either side of 0, counted as (k + 1) / (B + 1)
    (Davison & Hinkley) so that B resamples never claim p = 0: the smallest p they can show is 2 / (B + 1)."""
    k = min(int((diff <= 0).sum()), int((diff >= 0).sum()))
    return float(min(1.0, 2.0 * (k + 1) / (len(diff) + 1)))


def compare(a_correct, a_scores, b_correct, b_scores, level: float = 0.95, idx: np.ndarray | None = None) -> Comparison:
    """Paired bootstrap of the R@1 and AP differences (both methods resampled alike, on `idx`: a pair's block
    plan, or independent queries without), and the exact McNemar test of R@1 beside them."""
    a_correct, b_correct = np.asarray(a_correct, bool), np.asarray(b_correct, bool)
    a_scores, b_scores = np.asarray(a_scores, np.float64), np.asarray(b_scores, np.float64)
    if len(a_correct) != len(b_correct):
        raise ValueError(f"paired comparison needs the same queries: {len(a_correct)} against {len(b_correct)}")
    n01, n10, p = mcnemar_exact(a_correct, b_correct)
    idx = resample_indices(len(a_correct)) if idx is None else idx
    diff = average_precision(a_correct[idx], a_scores[idx]) - average_precision(b_correct[idx], b_scores[idx])
    point = average_precision(a_correct, a_scores)[0] - average_precision(b_correct, b_scores)[0]
    d = a_correct.astype(np.float64) - b_correct
    r1 = d[idx].mean(axis=1)
    return Comparison(n01, n10, p, interval(point, diff, level), two_sided_p(diff),
                      interval(float(d.mean()), r1, level), two_sided_p(r1))
