"""Why this run's numbers are not the paper's, one cause at a time (`report.differences` in params.yaml): each cause
is measured as the difference between two scorings of the same queries, B minus A, with a block-bootstrap interval.

A cause compares two pairs scored by one method (the database size: `summer@region__winter` against
`summer__winter`; the tunnel frames: `summer__winter` against `summer__winter@lit`; the thumbnails: a Gardens Point
pair against its degraded copy), or two methods on one pair (the authors' recipe against this run's; one descriptor
size against another). B's queries are matched to A's by image file and must be among them: every resample draws
blocks of A's queries in A's order (A's block plan), and B's statistic is taken over the drawn queries it has, so a
subset (the lit frames) is measured jointly with the whole, and equal query sets are a paired test. A method may name
a group (a CAE configuration without its seed): the mean of its seeds, the seeds drawn too in every resample (paired
by seed when both sides name the same group).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..retrieval.stats import Interval, average_precision, interval, resample_indices, seed_draws, two_sided_p
from ..methods.registry import is_trained


class DifferenceError(ValueError):
    """A report.differences entry that cannot be measured: the message names the entry and what to change."""


@dataclass(frozen=True)
class Scored:
    """One side of a difference: a method's top-1 decisions on a pair's queries, one row per seed."""

    pair: str
    method: str
    seeds: list[str]  # the method names averaged (one, or every seed of a group)
    images: tuple[str, ...]  # the pair's query images, in its query order
    correct: np.ndarray  # (seeds, queries) bool
    scores: np.ndarray  # (seeds, queries) cosine similarity of the top-1 match
    block: int  # the pair's block length (its evaluation's BlockPlan)

    def r1(self, cols: np.ndarray | None = None) -> np.ndarray:
        """Recall@1 per seed over the queries `cols` (all without)."""
        c = self.correct if cols is None else self.correct[:, cols]
        return c.mean(axis=1)

    def ap(self, cols: np.ndarray | None = None) -> np.ndarray:
        """AP of the top-1 decisions per seed over the queries `cols` (all without)."""
        c, s = (self.correct, self.scores) if cols is None else (self.correct[:, cols], self.scores[:, cols])
        return np.array([average_precision(ci, si)[0] for ci, si in zip(c, s)])


@dataclass(frozen=True)
class Effect:
    """One cause's measured effect: B minus A in R@1 and AP, with intervals and two-sided bootstrap p-values."""

    cause: str
    a: Scored
    b: Scored
    shared: int  # B's queries among A's (all of B's: checked)
    r1: Interval
    r1_p: float
    ap: Interval
    ap_p: float

    def row(self) -> dict:
        def side(s: Scored) -> str:
            seeds = f", mean of {len(s.seeds)} seeds" if len(s.seeds) > 1 else ""
            return f"{s.method}{seeds} on {s.pair}"

        return {"cause": self.cause, "A": side(self.a), "B": side(self.b),
                "queries (A / B)": f"{len(self.a.images)} / {len(self.b.images)}",
                "R@1 A": round(float(self.a.r1().mean()), 3), "R@1 B": round(float(self.b.r1().mean()), 3),
                "ΔR@1 [95%]": str(self.r1), "p (ΔR@1)": self.r1_p,
                "AP A": round(float(self.a.ap().mean()), 3), "AP B": round(float(self.b.ap().mean()), 3),
                "ΔAP [95%]": str(self.ap), "p (ΔAP)": self.ap_p, "block": self.a.block}


def seeds_of(methods: list[str], method: str) -> list[str]:
    """The method names `method` stands for: itself, or every seed of a CAE group (`cae <backbone> <shape>`)."""
    if method in methods:
        return [method]
    return [m for m in methods if is_trained(m) and "+" not in m and m.rsplit("_s", 1)[0] == method]


def scored(results, split, pair: str, method: str, where: str) -> Scored:
    """A side of a difference from the saved results (pair_results.PairResults by pair) and the split's test pairs."""
    from .pair_results import top1

    if pair not in results:
        raise DifferenceError(f"{where}: pair {pair!r} has no evaluation results; it must be one of split.pairs {list(results)}")
    r = results[pair]
    names = seeds_of(list(r.summary["methods"]), method)
    if not names:
        raise DifferenceError(f"{where}: pair {pair} scored no method {method!r} (nor a CAE group of that name); its methods: "
                              f"{sorted(r.summary['methods'])}")
    decisions = [top1(r, m) for m in names]
    database, _, query = pair.partition("__")
    return Scored(pair, method, names, split.pair(database, query, "test").query.images,
                  np.stack([c for c, _ in decisions]), np.stack([s for _, s in decisions]), r.plan.block)


def _paired_seeds(a: Scored, b: Scored, resamples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Each resample's seeds of A and of B: the same draw when both sides average the same methods (one model
    scored twice), independent draws otherwise."""
    da = seed_draws(len(a.seeds), resamples, seed)
    db = da if a.seeds == b.seeds else seed_draws(len(b.seeds), resamples, seed + 7)
    return da, db


def effect(cause: str, a: Scored, b: Scored, resamples: int = 1000, seed: int = 0, level: float = 0.95) -> Effect:
    """B minus A in R@1 and AP (see the module docstring); B's queries must all be A's."""
    position = {img: i for i, img in enumerate(a.images)}
    missing = [img for img in b.images if img not in position]
    if missing:
        raise DifferenceError(f"{cause}: {len(missing)} of B's {len(b.images)} queries ({b.pair}) are not queries of A "
                              f"({a.pair}), e.g. {missing[0]}; B's queries must be among A's")
    b_at = np.full(len(a.images), -1)  # A's query i is B's query b_at[i] (-1: not B's)
    b_at[[position[img] for img in b.images]] = np.arange(len(b.images))
    idx = resample_indices(len(a.images), resamples, seed, a.block)
    sa, sb = _paired_seeds(a, b, resamples, seed)
    r1 = np.empty(resamples)
    ap = np.empty(resamples)
    for k in range(resamples):
        cols_b = b_at[idx[k]]
        cols_b = cols_b[cols_b >= 0]
        a_rows, b_rows = sa[k], sb[k]
        ra = a.correct[a_rows][:, idx[k]].mean()
        rb = b.correct[b_rows][:, cols_b].mean()
        r1[k] = rb - ra
        apa = np.mean([average_precision(a.correct[s, idx[k]], a.scores[s, idx[k]])[0] for s in a_rows])
        apb = np.mean([average_precision(b.correct[s, cols_b], b.scores[s, cols_b])[0] for s in b_rows])
        ap[k] = apb - apa
    point_r1 = float(b.r1().mean() - a.r1().mean())
    point_ap = float(b.ap().mean() - a.ap().mean())
    return Effect(cause, a, b, len(b.images), interval(point_r1, r1, level), two_sided_p(r1),
                  interval(point_ap, ap, level), two_sided_p(ap))


def measure(entries, results, split, resamples: int = 1000) -> list[Effect]:
    """Every `report.differences` entry measured on the saved results."""
    out = []
    for i, e in enumerate(entries):
        where = f"report.differences[{i}] ({e.cause})"
        out.append(effect(e.cause, scored(results, split, e.a.pair, e.a.method, f"{where}.a"),
                          scored(results, split, e.b.pair, e.b.method, f"{where}.b"), resamples))
    return out


COLUMNS = ["cause", "A", "B", "queries (A / B)", "R@1 A", "R@1 B", "ΔR@1 [95%]", "p (ΔR@1)", "AP A", "AP B", "ΔAP [95%]",
           "p (ΔAP)", "block"]


def table(effects: list[Effect]) -> pd.DataFrame:
    """One row per measured cause (the report's `differences` table; no rows when report.differences is empty)."""
    return pd.DataFrame([e.row() for e in effects], columns=COLUMNS)
