"""report.differences (issue 44): a cause measured as B minus A on the same test queries, B's queries among A's."""
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pytest

from caevpr.report import differences as D
from caevpr.config.params import ParamsError, load, parse
from caevpr.report.pair_results import PairResults
from caevpr.retrieval.stats import average_precision, mean_interval, resample_indices

N = 300


@dataclass
class _Queries:
    images: tuple


@dataclass
class _Pair:
    query: _Queries


class _Split:
    """What differences reads of a split: each test pair's query images."""

    def __init__(self, queries: dict):
        self.queries = queries

    def pair(self, database, query, region):
        return _Pair(_Queries(self.queries[f"{database}__{query}"]))


def _results(name: str, scored: dict, block: int = 5) -> PairResults:
    rows = [pd.DataFrame({"method": m, "query": np.arange(len(c)), "rank": np.where(c, 1, 0), "top1_correct": c.astype(int),
                          "top1_similarity": s}) for m, (c, s) in scored.items()]
    summary = {"label": name, "methods": {m: {} for m in scored}, "bootstrap": {
        "block": block, "window": 5, "estimated": 3.0, "resamples": 1000, "seed": 0}}
    return PairResults(name, summary, pd.DataFrame(), pd.DataFrame(), pd.DataFrame(), pd.concat(rows, ignore_index=True))


def _decisions(rng, p: float, n: int = N):
    """Top-1 decisions along a route: correct in runs (neighbouring queries fail together), scores higher when correct."""
    runs = np.repeat(rng.random(n // 10) < p, 10)
    return runs, np.where(runs, 0.6, 0.4) + 0.05 * rng.random(n)


IMAGES = tuple(f"winter/{i:05d}.png" for i in range(N))


def test_one_scoring_against_itself_differs_by_nothing():
    c, s = _decisions(np.random.default_rng(0), 0.5)
    results = {"a__b": _results("a__b", {"raw x": (c, s)})}
    e = D.effect("none", *(D.scored(results, _Split({"a__b": IMAGES}), "a__b", "raw x", "t") for _ in range(2)))
    assert e.r1.value == e.r1.low == e.r1.high == 0 and e.ap.value == e.ap.low == e.ap.high == 0 and e.r1_p == 1.0


def test_two_methods_on_one_pair_are_compared_query_by_query():
    rng = np.random.default_rng(1)
    c, s = _decisions(rng, 0.3)
    better = c.copy()
    better[rng.choice(np.flatnonzero(~c), 60, replace=False)] = True  # 60 more queries right
    results = {"a__b": _results("a__b", {"cae x 4_c1_s43": (c, s), "cae x 4_c1_authors_s43": (better, s)})}
    sp = _Split({"a__b": IMAGES})
    e = D.effect("recipe", D.scored(results, sp, "a__b", "cae x 4_c1_s43", "a"),
                 D.scored(results, sp, "a__b", "cae x 4_c1_authors_s43", "b"))
    assert e.r1.value == pytest.approx(60 / N) and e.r1.low > 0.1 and e.r1_p < 0.01
    assert e.ap.value == pytest.approx(average_precision(better, s)[0] - average_precision(c, s)[0])
    # paired: the difference's interval is narrower than B's own R@1 interval in the same blocks
    alone = mean_interval(better, idx=resample_indices(N, block=5))
    assert e.r1.high - e.r1.low < alone.high - alone.low
    row = e.row()
    assert row["R@1 B"] == round(float(better.mean()), 3) and row["queries (A / B)"] == f"{N} / {N}"


def test_a_subset_of_the_queries_is_measured_jointly_with_the_whole():
    """The tunnel frames: B scores the lit queries only (its own decisions on them); B minus A is the change from
    leaving the dark ones out."""
    rng = np.random.default_rng(2)
    c, s = _decisions(rng, 0.5)
    dark = np.zeros(N, bool)
    dark[100:130] = True
    c[dark] = False  # the tunnel: every dark query fails
    lit = ~dark
    results = {"s__w": _results("s__w", {"raw x": (c, s)}), "s__w@lit": _results("s__w@lit", {"raw x": (c[lit], s[lit])})}
    sp = _Split({"s__w": IMAGES, "s__w@lit": tuple(np.asarray(IMAGES)[lit])})
    e = D.effect("tunnel frames", D.scored(results, sp, "s__w", "raw x", "a"), D.scored(results, sp, "s__w@lit", "raw x", "b"))
    assert e.r1.value == pytest.approx(c[lit].mean() - c.mean()) and e.r1.value > 0
    assert e.r1.low > 0 and e.shared == lit.sum()
    assert e.r1.low <= e.r1.value <= e.r1.high
    with pytest.raises(D.DifferenceError, match=r"not queries of A"):  # A's queries must hold B's
        D.effect("backwards", D.scored(results, sp, "s__w@lit", "raw x", "a"), D.scored(results, sp, "s__w", "raw x", "b"))


def test_a_group_is_the_mean_of_its_seeds_and_the_seeds_are_drawn_too():
    rng = np.random.default_rng(3)
    seeds = {f"cae x 4_c1_s{k}": _decisions(rng, p) for k, p in ((43, 0.3), (44, 0.5), (45, 0.7))}
    raw = _decisions(rng, 0.3)
    results = {"a__b": _results("a__b", {"raw x": raw, **seeds})}
    sp = _Split({"a__b": IMAGES})
    group = D.scored(results, sp, "a__b", "cae x 4_c1", "b")
    assert group.seeds == list(seeds) and group.correct.shape == (3, N)
    e = D.effect("cae", D.scored(results, sp, "a__b", "raw x", "a"), group)
    assert e.r1.value == pytest.approx(np.mean([c.mean() for c, _ in seeds.values()]) - raw[0].mean())
    one_level = D.effect("cae", D.scored(results, sp, "a__b", "raw x", "a"), D.scored(results, sp, "a__b", "cae x 4_c1_s44", "b"))
    assert (e.r1.high - e.r1.low) > (one_level.r1.high - one_level.r1.low)  # seeds 0.3-0.7 apart widen it
    with pytest.raises(D.DifferenceError, match=r"scored no method 'cae y'"):
        D.scored(results, sp, "a__b", "cae y", "report.differences[0].b")


def test_report_differences_name_pairs_of_the_configuration():
    raw = load().model_dump()
    entry = {"cause": "database size", "a": {"pair": "night__snow", "method": "raw x"}, "b": {"pair": "nowhere", "method": "raw x"}}
    with pytest.raises(ParamsError, match=r"report.differences\[0\].b.pair='nowhere'"):
        parse({**raw, "report": {**raw["report"], "differences": [entry]}})
    ok = {**entry, "b": {"pair": "sun_cloud__snow", "method": "raw x"}}
    assert parse({**raw, "report": {**raw["report"], "differences": [ok]}}).report.differences[0].cause == "database size"
    assert D.table([]).columns[0] == "cause"
