"""Bootstrap intervals and paired tests against cases with a known answer."""
import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest
from sklearn.metrics import average_precision_score

from caevpr.retrieval import stats
from caevpr.report import pair_results


def _saved(kind: str, backbone: str, label: str, group: str | None = None, seed: int | None = None, **numbers) -> dict:
    """A method's entry in metrics.json as the evaluation writes it (evaluate.MethodResult.summary)."""
    name = f"{kind} {backbone}"
    return {"label": label, "kind": kind, "backbone": backbone, "group": group or name, "seed": seed, **numbers}


def test_all_correct_queries_have_a_zero_width_interval_and_half_correct_ones_a_known_width():
    assert str(stats.mean_interval(np.ones(200))) == "1.000 [1.000, 1.000]"
    half = stats.mean_interval(np.r_[np.ones(500), np.zeros(500)])
    assert half.value == 0.5
    se = np.sqrt(0.25 / 1000)  # the binomial standard error: the interval is about +-1.96 of it
    assert abs((half.high - half.low) / 2 - 1.96 * se) < 0.004 and 0.5 in half


def test_a_tiny_case_by_hand():
    """Two queries, one right: the resampled Recall@1 is 0, 0.5 or 1 with probabilities 1/4, 1/2, 1/4."""
    idx = stats.resample_indices(2, resamples=20000)
    means = np.array([1.0, 0.0])[idx].mean(axis=1)
    assert abs((means == 0.5).mean() - 0.5) < 0.02 and abs((means == 1).mean() - 0.25) < 0.02
    iv = stats.mean_interval(np.array([1.0, 0.0]), idx=idx)
    assert (iv.low, iv.high) == (0.0, 1.0)


def test_the_same_seed_gives_the_same_interval():
    x = np.random.default_rng(1).random(300) > 0.4
    assert stats.mean_interval(x) == stats.mean_interval(x)


def test_average_precision_is_scikit_learns_with_ties_and_in_every_row():
    rng = np.random.default_rng(2)
    for _ in range(50):
        n = int(rng.integers(2, 40))
        correct = rng.random(n) > 0.5
        scores = np.round(rng.random(n), 1)  # many ties
        want = average_precision_score(correct, scores) if correct.any() else 0.0
        assert stats.average_precision(correct, scores)[0] == pytest.approx(want, abs=1e-12)
    c, s = rng.random((5, 30)) > 0.5, np.round(rng.random((5, 30)), 1)
    assert np.allclose(stats.average_precision(c, s), [average_precision_score(ci, si) for ci, si in zip(c, s)])


def test_mcnemar_is_scipys_exact_binomial_test():
    rng = np.random.default_rng(3)
    for _ in range(30):
        a, b = rng.random(60) > 0.4, rng.random(60) > 0.6
        n01, n10, p = stats.mcnemar_exact(a, b)
        assert (n01, n10) == ((a & ~b).sum(), (~a & b).sum())
        assert p == pytest.approx(binomtest(n01, n01 + n10, 0.5).pvalue if n01 + n10 else 1.0)
    assert stats.mcnemar_exact(np.ones(5, bool), np.ones(5, bool))[2] == 1.0


def test_a_clearly_better_method_is_significant_and_a_copy_is_not():
    rng = np.random.default_rng(4)
    truth = rng.random(400)
    good = (truth > 0.2, truth + rng.normal(0, 0.1, 400))
    bad = (truth > 0.6, rng.random(400))
    c = stats.compare(*good, *bad)
    assert c.mcnemar_p < 1e-6 and c.ap_difference.low > 0 and c.ap_p < 0.01
    # no resample crosses zero here, and 1000 resamples cannot show a p below 2 / 1001 (never "p = 0")
    assert c.ap_p == pytest.approx(2 / (stats.RESAMPLES + 1))
    same = stats.compare(*good, *good)
    assert same.mcnemar_p == 1.0 and same.ap_difference.value == 0 and same.ap_p == 1.0
    with pytest.raises(ValueError, match="same queries"):
        stats.compare(good[0][:10], good[1][:10], *bad)


def _pair_results(n: int = 80, seed: int = 5):
    """A pair's saved results with a CAE, its raw map and three PCA variants (per-query top-1 decisions at full
    precision), and validation results in which the 4-d PCA-whitening is the best of the PCA family."""
    import pandas as pd

    rng = np.random.default_rng(seed)
    truth = rng.random(n)
    decisions = {"cae b 4-4-4_c1_s43": (truth > 0.1, truth), "raw b": (truth > 0.7, rng.random(n)),
                 "pca_whiten b 4": (truth > 0.5, rng.random(n)), "pca b 4": (truth > 0.6, rng.random(n)),
                 "pca b 8": (truth > 0.3, rng.random(n))}
    per_query = pd.concat([pd.DataFrame({"method": m, "query": np.arange(n), "rank": np.where(c, 1, 0),
                                         "top1_correct": c.astype(int), "top1_similarity": sim})
                           for m, (c, sim) in decisions.items()])
    bootstrap = {"block": 4, "window": 3, "estimated": 2.5, "resamples": 1000, "seed": 0}
    summary = {"label": "dbA vs. qB", "queries": n, "bootstrap": bootstrap, "methods": {
        "cae b 4-4-4_c1_s43": _saved("cae", "b", "OursE 4-4-4 c1 (4-d)", group="cae b 4-4-4_c1", AP=0.9, dim=4, seed=43),
        "raw b": _saved("raw", "b", "b raw", AP=0.3, dim=100),
        "pca_whiten b 4": _saved("pca_whiten", "b", "b PCA-whitened (4-d)", AP=0.5, dim=4),
        "pca b 4": _saved("pca", "b", "b PCA (4-d)", AP=0.4, dim=4),
        "pca b 8": _saved("pca", "b", "b PCA (8-d)", AP=0.95, dim=8)}}  # better, but not of the CAE's size
    retrievals = pd.DataFrame({"method": per_query["method"], "query": per_query["query"], "rank": 1, "database": "d",
                               "similarity": per_query["top1_similarity"], "correct": per_query["top1_correct"].astype(bool)})
    r = pair_results.PairResults("a__b", summary, pd.DataFrame(), pd.DataFrame(), retrievals, per_query)
    validation = {"pair": "a__b", "queries": 40, "methods": {m: {"R@1": 0.5, "AP": ap} for m, ap in (
        ("cae b 4-4-4_c1_s43", 0.9), ("raw b", 0.3), ("pca_whiten b 4", 0.6), ("pca b 4", 0.5), ("pca b 8", 0.99))}}
    return r, decisions, truth, validation


def test_the_reports_comparisons_read_the_saved_top1_decisions_on_the_pairs_blocks():
    from caevpr.report import tables

    r, decisions, truth, validation = _pair_results()
    r.validation = validation
    t = tables.comparisons({"a__b": r})
    assert list(t["B"]) == ["b raw", "b PCA-whitened (4-d)"]
    assert t["compared"].iloc[1].startswith("PCA rival (b PCA-whitened (4-d): the highest validation AP (0.600)")
    raw = t.iloc[0]
    assert raw["A right, B wrong"] == ((truth > 0.1) & ~(truth > 0.7)).sum() and raw["B right, A wrong"] == 0
    assert raw["R@1(A) - R@1(B)"] == pytest.approx((truth > 0.1).mean() - (truth > 0.7).mean())
    assert raw["R@1 diff low"] > 0 and raw["R@1 p"] < 0.01 and raw["AP diff low"] > 0 and raw["seed"] == 43
    assert raw["bootstrap block"] == 4  # the block plan the evaluation saved
    # the paired differences are drawn on the pair's blocks: stats.compare on the same index matrix
    c = stats.compare(*decisions["cae b 4-4-4_c1_s43"], *decisions["raw b"], idx=stats.resample_indices(80, block=4))
    assert (raw["AP diff low"], raw["AP diff high"]) == pytest.approx((c.ap_difference.low, c.ap_difference.high))
    # results saved without validation queries: no rival is chosen for them (never on the test queries)
    r.validation = None
    assert list(tables.comparisons({"a__b": r})["B"]) == ["b raw"]


def test_no_rival_or_best_moves_when_only_the_test_queries_change():
    """The PCA rival is the validation queries' choice: making another member the best on the test queries (its
    saved AP and every test decision) changes neither the rival nor the summary's rival line. (On the code before
    issue 43, which took the member with the highest test AP, the rival moved to the PCA (4-d) here.)"""
    from caevpr.report import tables
    from caevpr.report import summary

    r, decisions, truth, validation = _pair_results()
    r.validation = validation  # set, not passed: the code before issue 43 ignored it
    before = tables.comparisons({"a__b": r})
    # the test queries now favour the plain PCA (4-d): perfect decisions and the highest saved test AP
    pq, ret = r.first_correct, r.retrievals
    pq.loc[pq["method"] == "pca b 4", ["rank", "top1_correct"]] = 1
    ret.loc[ret["method"] == "pca b 4", "correct"] = True
    r.summary["methods"]["pca b 4"]["AP"] = 0.99
    after = tables.comparisons({"a__b": r})
    assert list(after["B"]) == list(before["B"]) == ["b raw", "b PCA-whitened (4-d)"]
    ranked = tables.over_seeds({"a__b": r})
    verdicts = pd.DataFrame({"verdict": ["holds"], "claim": ["c"]})
    line = summary.of_run(ranked, after, verdicts).pairs[0]
    assert line.pca.label == "b PCA-whitened (4-d), chosen on validation"


def _chain(rng, n: int, rate: float, stay: float) -> np.ndarray:
    """Per-query successes of a two-state Markov chain: each query keeps its predecessor's outcome with
    probability `stay`, else draws afresh (success with probability `rate`): the stationary rate is `rate`,
    and runs of successes and failures last about 1 / (1 - stay) queries, as along a route."""
    fresh, keep = rng.random(n) < rate, rng.random(n) < stay
    x = np.empty(n, bool)
    x[0] = fresh[0]
    for i in range(1, n):
        x[i] = x[i - 1] if keep[i] else fresh[i]
    return x


def test_the_block_bootstrap_covers_the_rate_of_correlated_queries_where_the_independent_one_does_not():
    """200 synthetic journeys of 1420 queries (Nordland's test count) with correlated successes at a known rate of
    0.4: the block bootstrap's 95% interval (the block length by stats.block_length, as the evaluation sets it)
    covers 0.4 in 90-99% of them, the independent bootstrap's in far fewer."""
    rng = np.random.default_rng(0)
    trials, rate, covered = 200, 0.4, {"block": 0, "independent": 0}
    blocks = []
    for k in range(trials):
        x = _chain(rng, 1420, rate, stay=0.9)
        plan = stats.block_length([x], window=5)
        blocks.append(plan.block)
        covered["block"] += rate in stats.mean_interval(x, idx=stats.resample_indices(len(x), seed=k, block=plan.block))
        covered["independent"] += rate in stats.mean_interval(x, idx=stats.resample_indices(len(x), seed=k))
    share = {k: v / trials for k, v in covered.items()}
    print(f"coverage of the 95% intervals over {trials} trials: {share}; median block {np.median(blocks):.0f} queries")
    assert 0.90 <= share["block"] <= 0.99
    assert share["independent"] < 0.6


def test_the_block_length_is_never_shorter_than_the_ground_truth_window_nor_longer_than_half_the_queries():
    rng = np.random.default_rng(1)
    independent = rng.random(500) < 0.5
    assert stats.block_length([independent], window=5).block == 5  # no dependence: the window sets it
    runs = np.repeat(rng.random(50) < 0.5, 10)  # runs of 10 queries
    plan = stats.block_length([independent, runs], window=5)
    assert plan.block > 5 and plan.block == int(np.ceil(plan.estimated))  # the most dependent method sets it
    assert stats.block_length([np.repeat([True, False], 50)], window=5).block <= 50
    assert stats.block_length([np.ones(100, bool)], window=3).block == 3  # a constant series: the window
    idx = stats.resample_indices(100, resamples=50, block=10)
    starts = idx[:, ::10]  # every block is 10 consecutive queries, wrapping round the end
    assert ((idx.reshape(50, 10, 10) - starts[:, :, None]) % 100 == np.arange(10)).all()
    assert stats.BlockPlan.of_dict(plan.as_dict()) == plan and stats.BlockPlan.of_dict(None).block == 1


def test_a_mean_over_seeds_resamples_the_seeds_too():
    """Two seeds that disagree on every query: resampling the queries alone sees a constant mean of 0.5 (a
    zero-width interval); resampling the seeds too (two levels) gives the interval their disagreement earns."""
    n = 300
    a = np.arange(n) % 2 == 0
    per_query = np.stack([a, ~a])
    idx = stats.resample_indices(n, block=1)
    queries_only = stats.seed_mean_interval(per_query, idx=idx)
    assert queries_only.value == 0.5 and queries_only.high - queries_only.low < 0.15
    two = stats.seed_mean_interval(np.stack([np.ones(n, bool), np.zeros(n, bool)]), idx=idx, draws=stats.seed_draws(2))
    assert two.value == 0.5 and (two.low, two.high) == (0.0, 1.0)  # seed draws of (0, 0) and (1, 1) happen
    same = stats.seed_mean_interval(np.stack([a, a]), idx=idx, draws=stats.seed_draws(2))
    assert same == stats.mean_interval(a, idx=idx)  # identical seeds: the single seed's interval


def test_paper_vs_run_says_whether_the_papers_value_lies_in_the_runs_interval():
    import pandas as pd

    from caevpr.report import tables

    m = _saved("raw", "vgg16", "vgg16 raw (614400-d)", dim=614400)
    for k, (v, lo, hi) in {"AP": (0.75, 0.70, 0.80), "R@1": (0.60, 0.55, 0.65), "R@5": (0.8, 0.7, 0.9),
                           "R@10": (0.9, 0.85, 0.95)}.items():
        m.update({k: v, f"{k} low": lo, f"{k} high": hi})
    r = pair_results.PairResults("summer__winter", {"label": "dbSummer vs. qWinter", "methods": {"raw vgg16": m}},
                           pd.DataFrame(), pd.DataFrame(), pd.DataFrame())
    vs = tables.paper_vs_run({"summer__winter": r}, {"summer__winter": "Nordland"}, {"vgg16": "imagenet"})
    row = vs[(vs["method"] == "VGG16") & (vs["dataset"] == "Nordland")].set_index("metric")
    assert row.loc["R@1", "paper"] == 0.634 and row.loc["R@1", "paper inside the run's interval"]  # in [0.55, 0.65]
    assert row.loc["AP", "paper"] == 0.815 and not row.loc["AP", "paper inside the run's interval"]  # above 0.80
    assert vs[vs["method"] == "NetVLAD"]["paper inside the run's interval"].isna().all()  # no counterpart, no verdict


def test_the_headline_gives_the_cae_raw_map_and_pca_rival_with_ap_and_the_papers_values():
    """summary.of_run on a Nordland pair: the paper's 128-128-128 c1 CAE beside OursA's published row, the raw
    AlexNet conv5 beside the paper's AlexNet row, the PCA rival without one; the headline table says the same."""
    import pandas as pd

    from caevpr.report import tables
    from caevpr.report import summary

    def saved(kind, label, group, dim, r1, ap):
        m = _saved(kind, "alexnet_caffenet", label, group=group, dim=dim, seed=43 if kind == "cae" else None)
        return {**m, "R@1": r1, "R@1 low": r1 - 0.02, "R@1 high": r1 + 0.02, "AP": ap, "AP low": ap - 0.03, "AP high": ap + 0.03}

    methods = {
        "cae alexnet_caffenet 128-128-128_c1_s43": saved("cae", "OursA 128-128-128 c1 (4096-d)", "cae alexnet_caffenet 128-128-128_c1",
                                                         4096, 0.55, 0.60),
        "raw alexnet_caffenet": saved("raw", "alexnet_caffenet raw (272384-d)", "raw alexnet_caffenet", 272384, 0.40, 0.45),
        "pca_whiten alexnet_caffenet 4096": saved("pca_whiten", "alexnet_caffenet PCA-whitened (4096-d)",
                                                  "pca_whiten alexnet_caffenet 4096", 4096, 0.50, 0.70),
    }
    r = pair_results.PairResults("summer__winter", {"label": "dbSummer vs. qWinter", "methods": methods},
                           pd.DataFrame(), pd.DataFrame(), pd.DataFrame())
    ranked = tables.over_seeds({"summer__winter": r})
    comps = pd.DataFrame([{"Dataset": "dbSummer vs. qWinter", "A": "OursA 128-128-128 c1 (4096-d)", "B": b}
                          for b in ("alexnet_caffenet raw (272384-d)", "alexnet_caffenet PCA-whitened (4096-d)")])
    verdicts = pd.DataFrame({"verdict": ["holds"], "claim": ["c"]})
    s = summary.of_run(ranked, comps, verdicts, paper_datasets={"summer__winter": "Nordland"})
    cae, raw, pca = s.pairs[0].cae, s.pairs[0].raw, s.pairs[0].pca
    assert (cae.paper_r1, cae.paper_ap) == (0.962, 0.984)  # OursA (4096d) on Nordland, paper_table3.csv
    assert (raw.paper_r1, raw.paper_ap) == (0.910, 0.956)  # AlexNet
    assert pd.isna(pca.paper_r1) and pca.label == "alexnet_caffenet PCA-whitened (4096-d), chosen on validation"
    assert s.lines()[2].split() == ["OursA", "128-128-128", "c1", "(4096-d)", "R@1", "0.550", "[0.530,", "0.570]",
                                    "AP", "0.600", "[0.570,", "0.630]", "(paper:", "R@1", "0.962,", "AP", "0.984)"]
    t = s.table()
    assert list(t["method"]) == [cae.label, raw.label, pca.label]
    assert list(t["paper R@1"]) == ["0.962", "0.910", ""] and t.loc[2, "AP [95%]"] == "0.700 [0.670, 0.730]"
    # a pair that is none of the paper's datasets has no paper values
    assert (summary.of_run(ranked, comps, verdicts).table()["paper AP"] == "").all()


def _scores(rows):
    import pandas as pd

    cols = ["pair", "method", "label", "dim", "AP", "AP low", "R@1", "R@100%P", "distance gap"]
    return pd.DataFrame([dict(zip(cols, r)) for r in rows])


def _comparison(a, b, compared, r1, r1_p, ap, ap_p, low=None, seed=43, dataset="dbA vs. qB"):
    """A row of tables.comparisons: A against B, the paired bootstrap's R@1 and AP differences."""
    low = ap - 0.05 if low is None else low
    return {"Dataset": dataset, "A": a, "seed": seed, "B": b, "compared": compared, "R@1(A) - R@1(B)": r1,
            "R@1 diff low": r1 - 0.05, "R@1 diff high": r1 + 0.05, "R@1 p": r1_p, "AP(A) - AP(B)": ap,
            "AP diff low": low, "AP diff high": ap + 0.05, "AP p": ap_p}


def test_the_claims_table_gives_each_claim_a_verdict_from_the_saved_results():
    import pandas as pd

    from caevpr.report import claims

    scores = _scores([
        ("a", "raw b", "b raw", 100, 0.40, 0.35, 0.30, 0.05, 0.10),
        ("a", "cae b 8-8-16_c1", "OursE 8-8-16 c1 (1024-d)", 1024, 0.58, 0.50, 0.50, 0.20, 0.30),
        ("a", "cae b 8-8-64_c1", "OursE 8-8-64 c1 (4096-d)", 4096, 0.60, 0.55, 0.52, 0.25, 0.32),
    ])
    comps = pd.DataFrame([_comparison("OursE 8-8-64 c1 (4096-d)", "b raw", "raw map", 0.2, 1e-3, 0.2, 0.001),
                          _comparison("OursE 8-8-16 c1 (1024-d)", "OursE 8-8-64 c1 (4096-d)", "1024-d against 4096-d",
                                      -0.02, 0.4, -0.005, 0.6, low=-0.015)])
    t = claims.check(scores, comps, claims.stand_in(["b"], {})).set_index("claim")
    v = t["verdict"]
    assert v["The CAE beats its backbone's raw conv5 map in R@1 and AP on every pair"] == "holds"
    assert v["The CAE beats NetVLAD on most pairs"] == "cannot be tested here"
    nearly = "A 1024-d CAE is nearly as good as the 4096-d one (Figure 5)"
    assert v[nearly] == "holds"  # the paired AP difference's interval lies above -0.02
    assert "AP(1024-d) - AP(4096-d) -0.005 [-0.015, +0.045]" in t.loc[nearly, "evidence"]
    assert v["The c1 encoder beats c2 (Table 2)"] == "cannot be tested here"
    assert v["The CAE has a higher recall at 100% precision than the baselines (Figure 7)"] == "holds"
    whitened = _scores([("a", "cae_whiten b 8-8-64_c1+w1024", "OursE 8-8-64 c1 + whitening (1024-d)", 1024, 0.6, 0.5,
                         0.5, 0.40, 0.3)])  # the CAE's own codes whitened: not a baseline it must beat
    with_whitened = claims.check(pd.concat([scores, whitened], ignore_index=True), comps).set_index("claim")["verdict"]
    assert with_whitened["The CAE has a higher recall at 100% precision than the baselines (Figure 7)"] == "holds"
    whitened["method"] = "pca_whiten b 1024"  # a baseline that high: the claim fails
    with_pca = claims.check(pd.concat([scores, whitened], ignore_index=True), comps).set_index("claim")["verdict"]
    assert with_pca["The CAE has a higher recall at 100% precision than the baselines (Figure 7)"] == "does not hold"
    assert v["True and false matches are further apart in L2 distance than with the raw map (Figure 6)"] == "holds"
    assert t["evidence"].str.contains("stand-in backbone b").all()
    # the margin is stated, not the 4096-d CAE's own interval: a lower bound below -0.02 does not hold
    comps.loc[1, "AP diff low"] = -0.03
    assert claims.check(scores, comps).set_index("claim").loc[nearly, "verdict"] == "does not hold"
    # not significant, then worse
    comps.loc[0, ["R@1 p", "AP p"]] = 0.3
    assert claims.check(scores, comps).iloc[0]["verdict"] == "not significant at 0.05"
    comps.loc[0, ["R@1(A) - R@1(B)", "AP(A) - AP(B)"]] = [-0.2, -0.2]
    assert claims.check(scores, comps).iloc[0]["verdict"] == "does not hold"


def test_c1_against_c2_is_a_paired_test_on_the_ablation_pair():
    """tables.comparisons pairs the headline c1 CAE with the c2 one of the same d1, d2 and seed on the ablation
    pair only, and the 1024-d c1 CAE with the 4096-d one on every pair; the claim reads the paired R@1 test."""
    import pandas as pd

    from caevpr.report import claims
    from caevpr.report import tables

    rng = np.random.default_rng(7)
    n = 120
    truth = rng.random(n)
    decisions = {"cae b 8-8-64_c1_s43": truth > 0.2, "cae b 8-8-16_c1_s43": truth > 0.25, "cae b 8-8-12_c2_s43": truth > 0.6,
                 "cae b 8-8-12_c2_s44": truth > 0.6}
    methods = {m: _saved("cae", "b", f"OursE {m.split(' ')[2][:-4].replace('_', ' ')} ({d}-d)", group=m.rsplit("_s", 1)[0],
                         seed=int(m[-2:]), dim=d, AP=0.5, **{"R@1": 0.5, "R@100%P": 0.1, "distance gap": 0.1})
               for m, d in zip(decisions, (4096, 1024, 8448, 8448))}
    per_query = pd.concat([pd.DataFrame({"method": m, "query": np.arange(n), "rank": c.astype(int), "top1_correct": c.astype(int),
                                         "top1_similarity": truth}) for m, c in decisions.items()])
    results = {p: pair_results.PairResults(p, {"label": p, "queries": n, "methods": methods}, pd.DataFrame(), pd.DataFrame(),
                                     pd.DataFrame(), per_query) for p in ("abl", "other")}
    t = tables.comparisons(results, ablation_pair="abl")
    pairs = set(zip(t["Dataset"], t["A"], t["B"], t["compared"]))
    assert pairs == {("abl", "OursE 8-8-64 c1 (4096-d)", "OursE 8-8-12 c2 (8448-d)", "c1 against c2"),
                     ("abl", "OursE 8-8-16 c1 (1024-d)", "OursE 8-8-64 c1 (4096-d)", "1024-d against 4096-d"),
                     ("other", "OursE 8-8-16 c1 (1024-d)", "OursE 8-8-64 c1 (4096-d)", "1024-d against 4096-d")}
    scores = tables.over_seeds(results)
    v = claims.check(scores, t).set_index("claim")
    assert v.loc["The c1 encoder beats c2 (Table 2)", "verdict"] == "holds"
    evidence = v.loc["The c1 encoder beats c2 (Table 2)", "evidence"]
    assert "abl seed 43: OursE 8-8-64 c1 (4096-d) against OursE 8-8-12 c2 (8448-d): R@1 +0.4" in evidence


def test_the_claims_judge_the_paper_encoder_not_a_larger_c2_ablation():
    """configs/real.yaml's c2 CAE (8448-d) is larger than its 4096-d c1 one: the raw-map, recall-at-100%-precision
    and distance claims are about the c1 one, and c1 against c2 is its own claim."""
    import pandas as pd

    from caevpr.report import claims
    from caevpr.methods import registry

    scores = _scores([
        ("a", "raw b", "b raw", 100, 0.40, 0.35, 0.30, 0.05, 0.10),
        ("a", "cae b 8-8-64_c1", "OursA 8-8-64 c1 (4096-d)", 4096, 0.60, 0.55, 0.52, 0.25, 0.32),
        ("a", "cae b 8-8-12_c2", "OursA 8-8-12 c2 (8448-d)", 8448, 0.30, 0.25, 0.20, 0.01, 0.01),
    ])
    assert list(claims.largest_caes(scores)["label"]) == ["OursA 8-8-64 c1 (4096-d)"]
    v = claims.check(scores, pd.DataFrame(columns=["A", "B"])).set_index("claim")["verdict"]
    assert v["True and false matches are further apart in L2 distance than with the raw map (Figure 6)"] == "holds"
    assert v["The c1 encoder beats c2 (Table 2)"] == "cannot be tested here"  # no paired c1-c2 comparison given
    caes = [registry.Method("cae", "b", 4096, "b_8-8-64_c1_s43"), registry.Method("cae", "b", 8448, "b_8-8-12_c2_s43")]
    assert claims.headline(caes).shape == "8-8-64_c1" and claims.headline(caes[1:]).shape == "8-8-12_c2"
    assert claims.headline([]) is None
    # Figure 5's sweep adds larger c1 CAEs (16384-d): the headline stays the paper's 4096-d OursA, and without one
    # it is the largest c1
    sweep = [*caes, registry.Method("cae", "b", 16384, "b_8-8-256_c1_s43"), registry.Method("cae", "b", 256, "b_8-8-4_c1_s43")]
    assert claims.headline(sweep).shape == "8-8-64_c1" and claims.headline(sweep[2:]).shape == "8-8-256_c1"


def test_a_mean_over_seeds_has_the_seeds_range_and_the_interval_of_the_mean():
    """Two seeds of one CAE become one row: the mean, the range over seeds, and the two-level bootstrap interval of
    the mean (seeds drawn with replacement, queries resampled alike for the seeds drawn); identical seeds give the
    single seed's interval."""
    import pandas as pd

    from caevpr.report import tables
    from caevpr.retrieval import stats

    rng = np.random.default_rng(3)
    n = 200
    ranks = {43: rng.integers(0, 4, n), 44: rng.integers(0, 3, n)}  # 0: no correct match in the top N
    sim = {k: rng.random(n) for k in ranks}
    rows, fc, methods = [], [], {}
    for seed, r in ranks.items():
        name = f"cae b 4-4-4_c1_s{seed}"
        for q in range(n):
            rows.append({"method": name, "query": f"q{q}", "rank": 1, "database": "d", "similarity": sim[seed][q], "correct": r[q] == 1})
        fc.append(pd.DataFrame({"method": name, "query": np.arange(n), "rank": r}))
        methods[name] = {**_saved("cae", "b", "OursE 4-4-4 c1 (4-d)", group="cae b 4-4-4_c1", seed=seed), "dim": 4,
                         "R@1": float((r == 1).mean()), "R@5": float((r > 0).mean()), "R@10": float((r > 0).mean()),
                         "AP": float(stats.average_precision(r == 1, sim[seed])[0]),
                         "R@1 low": 0.0, "R@1 high": 1.0, "AP low": 0.0, "AP high": 1.0}
    res = pair_results.PairResults("a__b", {"label": "dbA vs. qB", "queries": n, "methods": methods}, pd.DataFrame(),
                             pd.DataFrame(), pd.DataFrame(rows), pd.concat(fc))
    row = tables.over_seeds({"a__b": res}).iloc[0]
    assert row["method"] == "cae b 4-4-4_c1" and row["seeds"] == 2
    r1 = [(ranks[k] == 1).mean() for k in ranks]
    assert row["R@1"] == pytest.approx(np.mean(r1)) and (row["R@1 min"], row["R@1 max"]) == (min(r1), max(r1))
    hits = np.stack([ranks[k] == 1 for k in ranks])
    want = stats.seed_mean_interval(hits, idx=stats.resample_indices(n), draws=stats.seed_draws(2))  # two levels
    assert (row["R@1 low"], row["R@1 high"]) == pytest.approx((want.low, want.high))
    queries_only = stats.mean_interval(hits.mean(axis=0))
    assert want.high - want.low > queries_only.high - queries_only.low  # the seeds' spread is inside the interval
    assert row["AP low"] <= row["AP"] <= row["AP high"] and 0 < row["AP high"] - row["AP low"] < 0.3
    same = stats.seed_mean_ap_interval(np.stack([ranks[43] == 1] * 2), np.stack([sim[43]] * 2))
    assert same == stats.ap_interval(ranks[43] == 1, sim[43])
    res.summary["not available"] = {"netvlad vgg16": "needs a checkpoint"}
    shown = tables.table3({"a__b": res})[1]
    assert "(seeds " in shown["R@1"].iloc[0] and "seeds" in shown
    assert shown["seeds"].tolist() == ["2", "–"]  # the method that could not run: a dash, not "nan"


def test_c1_against_c2_takes_the_headline_c1_cae_not_a_larger_one_of_the_sweep():
    """Table 2's claim pairs each c2 CAE with the headline c1 one of its d1, d2 and seed: the paper's 4096-d, not
    Figure 5's 16384-d end."""
    from caevpr.report import tables

    def cae(shape, dim):
        return {"kind": "cae", "backbone": "b", "seed": 43, "group": f"cae b {shape}", "dim": dim}

    info = {"cae b 8-8-64_c1_s43": cae("8-8-64_c1", 4096), "cae b 8-8-256_c1_s43": cae("8-8-256_c1", 16384),
            "cae b 8-8-16_c1_s43": cae("8-8-16_c1", 1024), "cae b 8-8-12_c2_s43": cae("8-8-12_c2", 8448)}
    pairs = tables._cae_pairs(info)
    assert ("cae b 8-8-64_c1_s43", "cae b 8-8-12_c2_s43", "c1 against c2") in pairs
    assert [p for p in pairs if p[2] == "c1 against c2"] == [("cae b 8-8-64_c1_s43", "cae b 8-8-12_c2_s43", "c1 against c2")]
    assert ("cae b 8-8-16_c1_s43", "cae b 8-8-64_c1_s43", "1024-d against 4096-d") in pairs
