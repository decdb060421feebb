"""The paper's claims, each checked against this run's saved results with a verdict.

Verdicts: "holds", "does not hold", "not significant at 0.05" (the direction agrees but the paired test cannot
tell it from chance), or "cannot be tested here" with the reason. Every row names what it compared; where the
run uses a stand-in backbone or dataset, the row says so.
"""
from __future__ import annotations

import pandas as pd

from ..methods.registry import Method, is_trained

ALPHA = 0.05
NEARLY = 0.02  # "nearly as good": the 95% interval of AP(1024-d) - AP(4096-d) lies above -NEARLY
PAPER_BACKBONES = ("alexnet", "alexnet_matconvnet", "alexnet_caffenet", "vgg16")
PAPER_DIM = 4096  # OursA's descriptor in the paper: 128 x 4 x 8 from AlexNet's conv5 at 480x640


def headline_order(shape: str, dim: int) -> tuple[bool, bool, int]:
    """How a CAE ranks as a run's headline one (figures 1 and 6, the claims, the summary): a `c1` encoder (the
    paper's; an ablation such as `c2` may be larger) before any other, then the paper's 4096-d size (Figure 5's
    sweep adds larger ones, which must not take OursA's place), then the larger."""
    return shape.endswith("_c1"), int(dim) == PAPER_DIM, int(dim)


def headline(caes: list[Method]) -> Method | None:
    """The headline CAE (headline_order); the first seed of equals."""
    return max(caes, key=lambda m: headline_order(m.shape, m.dim), default=None)


def _verdict(better: list[bool], significant: list[bool], everywhere: bool = True) -> str:
    """'holds' when A is better and significantly so on every pair (or on most, `everywhere=False`)."""
    n = len(better)
    need = n if everywhere else n // 2 + 1
    if sum(b and s for b, s in zip(better, significant)) >= need:
        return "holds"
    if sum(better) >= need:
        return f"not significant at {ALPHA}"
    return "does not hold"


def largest_caes(scores: pd.DataFrame) -> pd.DataFrame:
    """Per pair and backbone the headline CAE (headline_order: a c1 one, the paper's encoder, of the paper's 4096-d
    if there is one, else the largest), the first of equals; `scores` rows name a CAE as `cae <backbone> <shape>`."""
    cae = scores[scores["method"].str.startswith("cae ")]
    parts = cae["method"].str.split(" ")
    picks = [max(g.index, key=lambda i: headline_order(parts[i][2], cae.at[i, "dim"]))
             for _, g in cae.groupby(["pair", parts.str[1]])]
    return cae.loc[picks]


def check(scores: pd.DataFrame, comparisons: pd.DataFrame, stand_in: str = "") -> pd.DataFrame:
    """One row per claim. `scores`: tables.over_seeds (one row per pair and method, several seeds averaged);
    `comparisons`: tables.comparisons (paired block-bootstrap tests, one row per seed: a claim holds only if it
    holds for every seed); `stand_in`: what of the run is not the paper's (appended to every row)."""
    what = comparisons["compared"] if "compared" in comparisons else pd.Series("", index=comparisons.index, dtype=object)
    big = largest_caes(scores)
    rows = [beats_raw(comparisons[what == "raw map"], big), beats_netvlad(comparisons[what == "NetVLAD"]),
            nearly_as_good(comparisons[what == "1024-d against 4096-d"]), recall_at_full_precision(scores, big),
            c1_beats_c2(comparisons[what == "c1 against c2"], scores), distances_apart(scores, big)]
    return pd.DataFrame([{"claim": claim, "evidence": evidence + (f" ({stand_in})" if stand_in else ""), "verdict": verdict}
                         for claim, evidence, verdict in rows])


Claim = tuple[str, str, str]  # the claim, the evidence, the verdict


def beats_raw(vs_raw: pd.DataFrame, big: pd.DataFrame) -> Claim:
    """1. The CAE beats its backbone's raw map in R@1 and AP on every pair (`vs_raw`: the comparisons with it)."""
    claim = "The CAE beats its backbone's raw conv5 map in R@1 and AP on every pair"
    vs_raw = vs_raw[vs_raw["A"].isin(big["label"])]
    if vs_raw.empty:
        return claim, "no CAE and raw map to compare", "cannot be tested here"
    r1 = [(d > 0, p < ALPHA) for d, p in zip(vs_raw["R@1(A) - R@1(B)"], vs_raw["R@1 p"])]
    ap = [(d > 0, p < ALPHA) for d, p in zip(vs_raw["AP(A) - AP(B)"], vs_raw["AP p"])]
    verdicts = {_verdict(*zip(*r1)), _verdict(*zip(*ap))}
    verdict = "holds" if verdicts == {"holds"} else ("does not hold" if "does not hold" in verdicts else f"not significant at {ALPHA}")
    seeds = vs_raw["seed"] if "seed" in vs_raw and vs_raw["seed"].nunique() > 1 else [None] * len(vs_raw)
    ev = "; ".join(f"{d}{f' seed {s}' if s is not None else ''}: {a} against {b}: R@1 {r:+.3f} (p={p:.3g}), "
                   f"AP {x:+.3f} (p={q:.3g})" for d, s, a, b, r, p, x, q in zip(
        vs_raw["Dataset"], seeds, vs_raw["A"], vs_raw["B"], vs_raw["R@1(A) - R@1(B)"], vs_raw["R@1 p"],
        vs_raw["AP(A) - AP(B)"], vs_raw["AP p"])) + " (paired block bootstrap on the same test queries)"
    return claim, ev, verdict


def beats_netvlad(vs_nv: pd.DataFrame) -> Claim:
    """2. The CAE beats NetVLAD on most pairs."""
    claim = "The CAE beats NetVLAD on most pairs"
    if vs_nv.empty:
        return claim, "NetVLAD was not evaluated (it needs a Pitts30k checkpoint)", "cannot be tested here"
    ok = [(d > 0, p < ALPHA) for d, p in zip(vs_nv["R@1(A) - R@1(B)"], vs_nv["R@1 p"])]
    return (claim, f"R@1 better on {sum(b for b, _ in ok)} of {len(ok)} pairs, significantly on {sum(b and s for b, s in ok)}",
            _verdict(*zip(*ok), everywhere=False))


def nearly_as_good(small: pd.DataFrame) -> Claim:
    """3. A 1024-d CAE is nearly as good as the 4096-d one (Figure 5): paired, within a stated margin."""
    claim = "A 1024-d CAE is nearly as good as the 4096-d one (Figure 5)"
    if small.empty:
        return claim, "this run has no 1024-d and 4096-d c1 CAEs of one backbone and seed", "cannot be tested here"
    seeds = small["seed"] if small["seed"].nunique() > 1 else [None] * len(small)
    ev = "; ".join(f"{d}{f' seed {s}' if s is not None else ''}: AP(1024-d) - AP(4096-d) {x:+.3f} [{lo:+.3f}, {hi:+.3f}]"
                   for d, s, x, lo, hi in zip(small["Dataset"], seeds, small["AP(A) - AP(B)"], small["AP diff low"],
                                              small["AP diff high"]))
    return (claim, ev + f" (paired block bootstrap; nearly: the 95% interval above -{NEARLY})",
            "holds" if (small["AP diff low"] > -NEARLY).all() else "does not hold")


def recall_at_full_precision(scores: pd.DataFrame, big: pd.DataFrame) -> Claim:
    """4. The CAE has a higher recall at 100% precision than the baselines (Figure 7)."""
    claim = "The CAE has a higher recall at 100% precision than the baselines (Figure 7)"
    if big.empty:
        return claim, "no CAE", "cannot be tested here"
    wins, total = 0, 0
    for _, c in big.iterrows():
        # the baselines: not a CAE nor what is made of one (its whitened codes, `cae_whiten ...`)
        base = scores[(scores["pair"] == c["pair"]) & ~scores["method"].map(is_trained)]
        wins += int((c["R@100%P"] > base["R@100%P"]).all())
        total += 1
    return (claim, f"higher than every baseline on {wins} of {total} pairs (no interval: a single threshold)",
            "holds" if wins == total else "does not hold")


def c1_beats_c2(ablation: pd.DataFrame, scores: pd.DataFrame) -> Claim:
    """5. c1 beats c2 (Table 2): paired, on the ablation pair."""
    claim = "The c1 encoder beats c2 (Table 2)"
    if ablation.empty:
        has_c2 = scores["method"].str.startswith("cae ") & scores["method"].str.contains("_c2")
        return (claim, "no c2 configuration on the ablation pair (train.variants, report.ablation_pair)" if not has_c2.any()
                else "no c1 CAE of the c2 one's d1, d2 and seed on the ablation pair", "cannot be tested here")
    ok = [(d > 0, p < ALPHA) for d, p in zip(ablation["R@1(A) - R@1(B)"], ablation["R@1 p"])]
    ev = "; ".join(f"{d} seed {s}: {a} against {b}: R@1 {x:+.3f} [{lo:+.3f}, {hi:+.3f}] (p={p:.3g})"
                   for d, s, a, b, x, lo, hi, p in zip(ablation["Dataset"], ablation["seed"], ablation["A"], ablation["B"],
                                                      ablation["R@1(A) - R@1(B)"], ablation["R@1 diff low"],
                                                      ablation["R@1 diff high"], ablation["R@1 p"]))
    return claim, ev + " (paired block bootstrap on the ablation pair's test queries)", _verdict(*zip(*ok))


def distances_apart(scores: pd.DataFrame, big: pd.DataFrame) -> Claim:
    """6. True and false matches lie further apart than with the raw map (Figure 6)."""
    claim = "True and false matches are further apart in L2 distance than with the raw map (Figure 6)"
    gaps = []
    for _, c in big.iterrows():
        raw = scores[(scores["pair"] == c["pair"]) & (scores["method"] == f"raw {c['method'].split(' ')[1]}")]
        if len(raw):
            gaps.append((c["pair"], c["distance gap"], raw["distance gap"].iloc[0]))
    if not gaps:
        return claim, "no CAE and raw map", "cannot be tested here"
    return (claim, "; ".join(f"{p}: gap {a:.3f} against {b:.3f}" for p, a, b in gaps),
            "holds" if all(a > b for _, a, b in gaps) else "does not hold")


def stand_in(backbones: list[str], paper_datasets: dict) -> str:
    """What of a run is not the paper's: backbones other than AlexNet/VGG16, pairs that are none of its datasets."""
    notes = []
    other = [b for b in backbones if b not in PAPER_BACKBONES]
    if other:
        notes.append(f"stand-in backbone {', '.join(other)}, not the paper's AlexNet/VGG16")
    if not paper_datasets:
        notes.append("no pair is one of the paper's datasets")
    return "; ".join(notes)
