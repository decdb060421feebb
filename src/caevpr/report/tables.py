"""The paper's tables and figures, assembled only from the results the evaluation and training stages saved.

Table 2 (ablation over d1, d2, d3 and c1/c2), Table 3 (AP and Recall@N per pair and method, best in bold),
Figure 5 (AP against descriptor dimension), Figure 6 (L2-distance distributions of true and false matches),
Figure 7 (precision-recall curves with recall at 100% precision) and Figure 1 (queries and their retrievals).
Every one is labelled with the dataset, backbone, weights and dimension it comes from.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..methods import registry
from ..models.cae_name import CAEName
from ..run.atomic import atomic_write
from .claims import headline_order
from .pair_results import PairResults, scores, top1, validation_sources

AVERAGED = ("AP", "R@")  # the metrics whose range over seeds is shown, and whose interval is recomputed


def over_seeds(results: dict[str, PairResults]) -> pd.DataFrame:
    """`scores` with one row per pair and method group: CAEs of one configuration trained from several seeds
    become one row with the mean over seeds of every number, `seeds` (how many), `<metric> min`/`max` (the
    range over seeds) and the 95% interval of the mean, two levels: each resample draws seeds with replacement and
    blocks of queries (the pair's block plan, the same blocks for every seed drawn), from the saved per-query
    ranks and top-1 decisions. A single seed's row is as saved."""
    from ..retrieval import stats

    s = scores(results)
    rows = []
    for (pair, group), g in s.groupby(["pair", "group"], sort=False):
        row = {**g.iloc[0].to_dict(), "method": group, "seeds": len(g)}
        if len(g) > 1:
            r = results[pair]
            numeric = [c for c in g if pd.api.types.is_numeric_dtype(g[c]) and c not in ("dim", "seed", "seeds")]
            row.update({c: g[c].mean() for c in numeric})
            shown = [c for c in g if c.startswith(AVERAGED) and "(" not in c and not c.endswith((" low", " high"))]
            row.update({f"{c} {k}": getattr(g[c], k)() for c in shown for k in ("min", "max")})
            if r.first_correct is not None:
                fc = r.first_correct
                ranks = np.stack([fc.loc[fc["method"] == m, "rank"].to_numpy() for m in g["method"]])
                idx = r.plan.indices(ranks.shape[1])
                draws = stats.seed_draws(len(g), r.plan.resamples, r.plan.seed)
                for c in shown:
                    if c.startswith("R@") and c[2:].isdigit():
                        iv = stats.seed_mean_interval((ranks > 0) & (ranks <= int(c[2:])), idx=idx, draws=draws)
                        row[f"{c} low"], row[f"{c} high"] = iv.low, iv.high
                correct, sim = zip(*(top1(r, m) for m in g["method"]))
                iv = stats.seed_mean_ap_interval(np.stack(correct), np.stack(sim), idx=idx, draws=draws)
                row["AP low"], row["AP high"] = iv.low, iv.high
            else:  # results saved before per-query ranks: no interval rather than a wrong one
                row.update({c: np.nan for c in row if str(c).endswith((" low", " high"))})
        rows.append(row)
    return pd.DataFrame(rows)


def _bold_best(df: pd.DataFrame, group: str, cols: list[str]) -> pd.DataFrame:
    """The values as text to 3 decimals, the best of each group in bold, and each value's 95% interval
    (`<col> low`, `<col> high` columns, when present) after it: `0.420 [0.394, 0.446]`; a mean over several
    seeds also gets their range: `0.420 [0.394, 0.446] (seeds 0.410–0.431)`."""
    shown = df.copy()
    for c in cols:
        shown[c] = shown[c].map(lambda v: f"{v:.3f}")
        best = df.groupby(group)[c].transform("max")
        hit = np.isclose(df[c], best) & df[c].notna()
        shown.loc[hit, c] = "**" + shown.loc[hit, c] + "**"
        if f"{c} low" in df:
            ok = df[f"{c} low"].notna()
            shown.loc[ok, c] += " [" + df.loc[ok, f"{c} low"].map("{:.3f}".format) + ", " \
                + df.loc[ok, f"{c} high"].map("{:.3f}".format) + "]"
        if f"{c} min" in df:
            many = df[f"{c} min"].notna() & (df.get("seeds", 1) > 1)
            shown.loc[many, c] += " (seeds " + df.loc[many, f"{c} min"].map("{:.3f}".format) + "–" \
                + df.loc[many, f"{c} max"].map("{:.3f}".format) + ")"
    return shown.drop(columns=[x for x in shown if x.endswith((" low", " high", " min", " max"))])


def table3(results: dict[str, PairResults], methods: list[str] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The paper's Table 3: AP, R@1, R@5, R@10 per pair and method, and a row per method that could not be
    computed saying what it needs. Returns (numbers, Markdown-ready copy with the best value of each pair in
    bold). AP: recall over correct top-1 decisions (the authors' convention). CAEs trained from several seeds:
    one row, their mean, with a `seeds` column (`over_seeds`)."""
    s = over_seeds(results)
    if methods is not None:
        s = s[s["method"].isin(methods)]
    cols = ["AP", "R@1", "R@5", "R@10"]
    bounds = [f"{c} {b}" for c in cols for b in ("low", "high", "min", "max") if f"{c} {b}" in s]
    several = ["seeds"] if (s["seeds"] > 1).any() else []
    t = s[["Dataset", "label", *several, *cols, *bounds]].rename(columns={"label": "Method"}).assign(note="")
    missing = [{"Dataset": r.label, "Method": m, **{c: np.nan for c in cols}, "note": why}
               for r in results.values() for m, why in r.summary.get("not available", {}).items()]
    t = pd.concat([t, pd.DataFrame(missing)], ignore_index=True) if missing else t.reset_index(drop=True)
    order = {d: i for i, d in enumerate(dict.fromkeys(t["Dataset"]))}
    t = t.sort_values("Dataset", key=lambda c: c.map(order), kind="stable").reset_index(drop=True)
    shown = _bold_best(t, "Dataset", cols)
    for c in cols:
        shown.loc[t[c].isna(), c] = "–"
    if several:  # a row that could not be computed has no seeds: a dash, not "nan"
        shown["seeds"] = t["seeds"].map(lambda v: "–" if pd.isna(v) else str(int(v)))
    return t, shown


def not_available(results: dict[str, PairResults]) -> pd.DataFrame:
    rows = {m: why for r in results.values() for m, why in r.summary.get("not available", {}).items()}
    return pd.DataFrame([{"method": m, "status": why} for m, why in rows.items()])


def table2(results: dict[str, PairResults], pair: str) -> pd.DataFrame:
    """The paper's Table 2: the CAE configurations that ran, with d1, d2, d3, c1/c2, dimension and R@1 on `pair`
    (the mean over seeds, and how many, when several were trained)."""
    s = over_seeds({pair: results[pair]})
    s = s[s["kind"] == "cae"]
    rows = []
    for _, r in s.iterrows():
        n = CAEName.parse_shape(r["shape"])
        variant = n.variant + (f"_{n.recipe}" if n.recipe else "")  # (a recipe's CAE: its own row)
        rows.append({"Method": r["label"].split(" ")[0], "backbone": r["backbone"], "d1": n.d1, "d2": n.d2, "d3": n.d3,
                     "c1": "✓" if variant == "c1" else "×", "c2": "✓" if variant.startswith("c2") else "×",
                     "variant": variant, "Output dimension": r["dim"], "R@1": round(r["R@1"], 3), "seeds": r["seeds"]})
    return pd.DataFrame(rows).sort_values(["backbone", "variant", "d1", "d2", "d3"]).reset_index(drop=True)


PAPER_TABLE3 = Path(__file__).with_name("paper_table3.csv")
# the paper's method -> (descriptor kind, backbones that are its counterpart, what the paper's one was)
PAPER_METHODS = {
    "NetVLAD": ("netvlad", ("vgg16",), "NetVLAD (Pitts30k), PCA-whitened to 4096-d"),
    "AlexNet": ("raw", ("alexnet_matconvnet", "alexnet_caffenet", "alexnet"), "MatConvNet AlexNet (ImageNet), raw conv5"),
    "VGG16": ("raw", ("vgg16",), "VGG16 of the Pitts30k NetVLAD, raw conv5_3"),
    "OursA (4096d)": ("cae", ("alexnet_matconvnet", "alexnet_caffenet", "alexnet"), "CAE 128-128-128 c1 on MatConvNet AlexNet"),
    "OursV (4096d)": ("cae", ("vgg16",), "CAE 128-128-128 c1 on the NetVLAD VGG16"),
}


def validation_curves(train_dir: str | Path, configs, out: str | Path) -> pd.DataFrame:
    """Validation Recall@1/5 and loss at every evaluated epoch of every CAE configuration (epoch 0: untrained),
    from the training histories, written to `out` (CSV) for `dvc plots show`'s one chart of all of them."""
    cols = ["configuration", "epoch", "val_r1", "val_r5", "val_loss"]
    parts = [pd.read_csv(Path(train_dir) / f"{c}.csv").dropna(subset=["val_r1"]).assign(configuration=c)[cols] for c in configs]
    curves = pd.concat(parts) if parts else pd.DataFrame(columns=cols)
    with atomic_write(out) as tmp:
        curves.to_csv(tmp, index=False, float_format="%.6g")
    return curves


def paper_table3() -> pd.DataFrame:
    """The paper's published Table 3 (data file beside this module; never mixed into measured results)."""
    return pd.read_csv(PAPER_TABLE3, comment="#")


def paper_vs_run(results: dict[str, PairResults], pair_datasets: dict[str, str], weights: dict[str, str]) -> pd.DataFrame:
    """For every cell of the paper's Table 3: the paper's number, this run's counterpart and the difference,
    or why this run has none. `pair_datasets` maps this run's pairs to the paper's dataset names;
    `weights` gives each cached backbone's weights (the counterpart's weights are noted when they differ)."""
    paper = paper_table3()
    unknown = sorted(set(pair_datasets.values()) - set(paper["dataset"]))
    if unknown:
        raise ValueError(f"report.paper_datasets names {unknown}, which are not in the paper's Table 3: {sorted(set(paper['dataset']))}")
    by_dataset = {d: p for p, d in pair_datasets.items() if p in results}
    run = over_seeds(results)
    rows = []
    for _, cell in paper.iterrows():
        kind, backbones, what = PAPER_METHODS[cell["method"]]
        pair = by_dataset.get(cell["dataset"])
        found, why = None, ""
        if pair is None:
            why = f"no pair of this run is {cell['dataset']} (see report.paper_datasets)"
        else:
            here = run[(run["pair"] == pair) & (run["kind"] == kind) & run["backbone"].isin(backbones)]
            if kind == "cae":  # the paper's configuration; 4096-d at its 480x640 input, smaller below it
                here = here[here["shape"] == "128-128-128_c1"]
            if here.empty:
                why = f"this run has no {what}"
            else:
                found = here.iloc[0]
                b = found["backbone"]
                why = f"counterpart: {found['label']} ({weights.get(b, '?')} weights; the paper: {what})"
                if found["seeds"] > 1:
                    why += f"; mean of {found['seeds']} seeds"
                if kind == "cae" and int(found["dim"]) != 4096:
                    why += f"; {int(found['dim'])}-d at this run's input size, 4096-d at the paper's 480x640"
        for metric in ("AP", "R@1", "R@5", "R@10"):
            mine = None if found is None else round(float(found[metric]), 3)
            low, high = (None, None) if found is None or pd.isna(found.get(f"{metric} low")) else (
                round(float(found[f"{metric} low"]), 3), round(float(found[f"{metric} high"]), 3))
            inside = None if low is None else bool(low <= float(cell[metric]) <= high)
            rows.append({"dataset": cell["dataset"], "method": cell["method"], "metric": metric,
                         "paper": float(cell[metric]), "this run": mine, "run 95% low": low, "run 95% high": high,
                         "paper inside the run's interval": inside,
                         "difference": None if mine is None else round(mine - float(cell[metric]), 3), "note": why})
    return pd.DataFrame(rows)


RIVAL_FAMILY = registry.kinds("rivals")  # the PCA family a CAE is compared with


@dataclass(frozen=True)
class Rival:
    """The member of a family chosen for a CAE, and how: on which validation queries, by which score."""

    method: str
    note: str


def pca_rival(results: dict[str, PairResults], pair: str, cae: str) -> Rival | None:
    """The CAE's PCA rival on `pair`: of the PCA family on its backbone at the CAE's dimension (any dimension
    when none has it: a PCA is capped at the rank of the training maps, N - 1), the member with the highest AP on
    the validation queries (validation_sources), R@1 breaking ties. The test queries never choose it."""
    source = validation_sources(results).get(pair)
    if source is None:
        return None
    info, val = results[pair].summary["methods"], results[source].validation["methods"]
    family = [m for m, x in info.items() if x["kind"] in RIVAL_FAMILY and x["backbone"] == info[cae]["backbone"] and m in val]
    same = [m for m in family if info[m]["dim"] == info[cae]["dim"]]
    if not (same or family):
        return None
    best = max(same or family, key=lambda m: (val[m]["AP"], val[m]["R@1"]))
    where = results[source].validation.get("pair") or source
    return Rival(best, f"{info[best]['label']}: the highest validation AP ({val[best]['AP']:.3f}) of the "
                       f"{len(same or family)} PCA variants {'of its size' if same else 'fitted'}, on the validation queries of {where}")


def _cae_pairs(info: dict) -> list[tuple[str, str, str]]:
    """(A, B, what) for the paired claims among a pair's CAEs, same backbone and seed: the 1024-d c1 CAE against the
    4096-d one (Figure 5), and the headline c1 CAE against every c2 one of the same d1 and d2 (Table 2)."""
    caes = {m: x for m, x in info.items() if x["kind"] == "cae"}
    widths = lambda x: x["group"].rsplit("-", 1)[0]  # noqa: E731  (kind, backbone, d1-d2)
    out = []
    for a, x in caes.items():
        if not x["group"].endswith("_c1"):
            continue
        peers = [m for m, y in caes.items() if (y["backbone"], y["seed"]) == (x["backbone"], x["seed"]) and m != a]
        out += [(a, b, "1024-d against 4096-d") for b in peers
                if caes[b]["group"].endswith("_c1") and (x["dim"], caes[b]["dim"]) == (1024, 4096)]
        rank = lambda y: headline_order(y["group"], y["dim"])  # noqa: E731
        top = all(rank(caes[m]) <= rank(x) for m in peers if caes[m]["group"].endswith("_c1") and widths(caes[m]) == widths(x))
        out += [(a, b, "c1 against c2") for b in peers
                if top and caes[b]["group"].endswith("_c2") and widths(caes[b]) == widths(x)]
    return out


def comparisons(results: dict[str, PairResults], ablation_pair: str | None = None) -> pd.DataFrame:
    """Paired tests on the same queries, per pair: every CAE (each seed) against the raw map of its backbone,
    against NetVLAD and against its PCA rival (`pca_rival`: chosen on validation queries); and, for the claims,
    the 1024-d c1 CAE against the 4096-d one on every pair and c1 against c2 on `ablation_pair`. R@1 and AP:
    paired block bootstrap of the difference (the pair's block plan; 95% interval, two-sided p); the exact McNemar
    test of R@1 beside it, which assumes independent queries (secondary)."""
    from ..retrieval import stats

    rows = []
    for name, r in results.items():
        methods = list(r.summary["methods"])
        info = r.summary["methods"]
        idx = r.plan.indices(int(r.summary["queries"]))
        tests = []
        for cae in (m for m in methods if info[m]["kind"] == "cae"):
            backbone = info[cae]["backbone"]
            tests += [(cae, m, "raw map" if info[m]["kind"] == "raw" else "NetVLAD") for m in methods
                      if (info[m]["kind"], info[m]["backbone"]) == ("raw", backbone) or info[m]["kind"] == "netvlad"]
            rival = pca_rival(results, name, cae)
            if rival is not None:
                tests.append((cae, rival.method, f"PCA rival ({rival.note})"))
        tests += [t for t in _cae_pairs(info) if t[2] != "c1 against c2" or name == ablation_pair]
        for a, b, what in tests:
            c = stats.compare(*top1(r, a), *top1(r, b), idx=idx)
            rows.append({"Dataset": r.label, "A": info[a]["label"], "seed": info[a]["seed"], "B": info[b]["label"],
                         "compared": what, "queries": int(r.summary["queries"]),
                         "R@1(A) - R@1(B)": c.r1_difference.value, "R@1 diff low": c.r1_difference.low,
                         "R@1 diff high": c.r1_difference.high, "R@1 p": c.r1_p,
                         "AP(A) - AP(B)": c.ap_difference.value, "AP diff low": c.ap_difference.low,
                         "AP diff high": c.ap_difference.high, "AP p": c.ap_p,
                         "A right, B wrong": c.a_only, "B right, A wrong": c.b_only,
                         "R@1 McNemar p (independent queries)": c.mcnemar_p, "bootstrap block": r.plan.block})
    return pd.DataFrame(rows)
