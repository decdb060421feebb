"""The paper's tables and figures, assembled only from the results the evaluation and training stages saved.

Table 2 (ablation over d1, d2, d3 and c1/c2), Table 3 (AP and Recall@N per pair and method, best in bold),
Figure 5 (AP against descriptor dimension), Figure 6 (L2-distance distributions of true and false matches),
Figure 7 (precision-recall curves with recall at 100% precision) and Figure 1 (queries and their retrievals).
Every one is labelled with the dataset, backbone, weights and dimension it comes from.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from .io import atomic_write
from .methods import slug
from .plots import LINE_STYLES, family, family_colour, legend_below
from .images import read_image
from .data import EvalPair


@dataclass
class PairResults:
    """What the evaluation stage saved for one pair."""

    name: str
    summary: dict  # metrics.json
    pr: pd.DataFrame
    distances: pd.DataFrame
    retrievals: pd.DataFrame
    first_correct: pd.DataFrame | None = None  # method, query, rank of the first correct match (0: none); and
    # top1_correct, top1_similarity (full float32 precision) in results saved since block bootstraps
    validation: dict | None = None  # validation.json: every method's R@N and AP on the pair's validation queries

    @property
    def label(self) -> str:
        return self.summary["label"]

    @property
    def plan(self):
        """How this pair's queries are resampled (stats.BlockPlan, as the evaluation saved it)."""
        from .stats import BlockPlan

        return BlockPlan.of_dict(self.summary.get("bootstrap"))


def load(eval_dir: str | Path, plots_dir: str | Path, pair_names: list[str]) -> dict[str, PairResults]:
    """The saved results of the given pairs (in that order); a missing pair names the stage to run."""
    out = {}
    for name in pair_names:
        folder, plots = Path(eval_dir) / name, Path(plots_dir) / name
        if not (folder / "metrics.json").is_file():
            raise FileNotFoundError(f"{folder}: no evaluation results; run dvc repro (the evaluate stage of pair {name})")
        summary = json.loads((folder / "metrics.json").read_text())
        if (plots / "pr.csv").is_file():
            pr = pd.read_csv(plots / "pr.csv").drop(columns=["method", "order"]).rename(columns={"name": "method"})
            dist = pd.read_csv(plots / "distances.csv").drop(columns="method").rename(columns={"name": "method"})
        else:  # results saved before 2026-12-18: one file per method (and kind of match)
            pr, dist = [], []
            for method in summary["methods"]:
                pr.append(pd.read_csv(plots / "pr" / f"{slug(method)}.csv").assign(method=method))
                t, f = (pd.read_csv(plots / "distances" / f"{slug(method)}__{k}.csv") for k in ("true", "false"))
                dist.append(pd.DataFrame({"method": method, "distance": t["distance"], "true": t["count"], "false": f["count"]}))
            pr, dist = pd.concat(pr), pd.concat(dist)
        ranks = next((f for f in (folder / "per_query.csv", folder / "first_correct.csv") if f.is_file()), None)
        val = folder / "validation.json"
        out[name] = PairResults(name=name, summary=summary, pr=pr, distances=dist,
                                retrievals=pd.read_csv(folder / "retrievals.csv"),
                                first_correct=pd.read_csv(ranks) if ranks else None,
                                validation=json.loads(val.read_text()) if val.is_file() else None)
    return out


def scores(results: dict[str, PairResults]) -> pd.DataFrame:
    """One row per (pair, method) with every saved number, and the method's kind, backbone, group (the name
    without a CAE's seed) and shape (a CAE's `128-128-128_c1`)."""
    rows = []
    for r in results.values():
        for method, m in r.summary["methods"].items():  # kind, backbone, group and seed as the evaluation saved them
            row = {"pair": r.name, "Dataset": r.label, "method": method, **m}
            row["shape"] = row["group"][len(m["kind"]) + len(m["backbone"]) + 2:]
            rows.append(row)
    return pd.DataFrame(rows)


AVERAGED = ("AP", "R@")  # the metrics whose range over seeds is shown, and whose interval is recomputed


def over_seeds(results: dict[str, PairResults]) -> pd.DataFrame:
    """`scores` with one row per pair and method group: CAEs of one configuration trained from several seeds
    become one row with the mean over seeds of every number, `seeds` (how many), `<metric> min`/`max` (the
    range over seeds) and the 95% interval of the mean, two levels: each resample draws seeds with replacement and
    blocks of queries (the pair's block plan, the same blocks for every seed drawn), from the saved per-query
    ranks and top-1 decisions. A single seed's row is as saved."""
    from . import stats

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
        widths, variant = r["shape"].split("_", 1)
        d1, d2, d3 = (int(x) for x in widths.split("-"))
        rows.append({"Method": r["label"].split(" ")[0], "backbone": r["backbone"], "d1": d1, "d2": d2, "d3": d3,
                     "c1": "✓" if variant == "c1" else "×", "c2": "✓" if variant.startswith("c2") else "×",
                     "variant": variant, "Output dimension": r["dim"], "R@1": round(r["R@1"], 3), "seeds": r["seeds"]})
    return pd.DataFrame(rows).sort_values(["backbone", "variant", "d1", "d2", "d3"]).reset_index(drop=True)


SWEPT = ("cae", "pca", "pca_whiten", "pca_whiten_reg", "rp")  # families drawn as a line over their own dimensions in Figure 5


def _styles(s: pd.DataFrame) -> dict[str, str]:
    """A line style per backbone (the colour is the family's)."""
    return {b: LINE_STYLES[i % len(LINE_STYLES)] for i, b in enumerate(dict.fromkeys(s["backbone"]))}


def figure5(results: dict[str, PairResults], title: str) -> plt.Figure:
    """AP against descriptor dimension, as the paper's Figure 5: one line per family and backbone over its
    own dimensions (each CAE variant's sweep, PCA, PCA-whitening, random projection), with 95% intervals over
    queries as error bars (when saved) and, for several seeds, the CAE's range over seeds shaded; the methods
    of one size (the raw map, the poolings, NetVLAD) as horizontal reference lines. Colours: plots.FAMILY_COLOURS."""
    s = over_seeds(results)
    style = _styles(s)
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.6), squeeze=False, sharey=True)
    for ax, (name, r) in zip(axes[0], results.items()):
        here = s[(s["pair"] == name) & (s["kind"] != "cae_whiten")].copy()  # (beyond the paper: Table 3 has them)
        here["variant"] = np.where(here["kind"] == "cae", here["shape"].str.split("_", n=1).str[-1], "")
        for (kind, b, v), g in here[here["kind"].isin(SWEPT)].groupby(["kind", "backbone", "variant"], sort=False):
            g = g.sort_values("dim")
            seeds = int(g["seeds"].max())
            if kind == "cae":
                label = f"{g['label'].iloc[0].split(' ')[0]} {v} ({b})" + (f", mean of {seeds} seeds" if seeds > 1 else "")
            else:
                label = g["label"].iloc[0].rsplit(" (", 1)[0]  # "<backbone> PCA-whitened"
            colour = family_colour(kind, "_" + v)
            kw = dict(marker="o", ms=4, c=colour, ls=style[b], label=label)
            if "AP low" in g and g["AP low"].notna().all():
                err = np.vstack([g["AP"] - g["AP low"], g["AP high"] - g["AP"]]).clip(min=0)
                ax.errorbar(g["dim"], g["AP"], yerr=err, capsize=3, **kw)
            else:
                ax.plot(g["dim"], g["AP"], **kw)
            if kind == "cae" and seeds > 1 and "AP min" in g:
                ax.fill_between(g["dim"], g["AP min"], g["AP max"], color=colour, alpha=0.2, lw=0,
                                label=f"{label}: range over seeds")
        for _, row in here[~here["kind"].isin(SWEPT)].iterrows():
            ax.axhline(row["AP"], ls=style[row["backbone"]], lw=1.0, c=family_colour(row["kind"]), alpha=0.8,
                       label=f"{row['label']} (one size)")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("descriptor dimension")
        ax.set_title(r.label, fontsize=9)
        ax.set_ylim(0, 1.02)
    axes[0, 0].set_ylabel("AP")
    handles, labels = {}, {}
    for ax in axes[0]:  # every entry once, from whichever pair has it
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.suptitle(title, fontsize=10)
    legend_below(fig, list(handles.values()), list(handles), ncol=max(2, min(4, len(results))))
    return fig


def figure6(results: dict[str, PairResults], methods: list[str], title: str) -> plt.Figure:
    """L2-distance distributions of all true and all false query-database pairs, with their means marked."""
    fig, axes = plt.subplots(len(methods), len(results), figsize=(3.6 * len(results), 2.4 * len(methods)),
                             squeeze=False, sharex=True)
    for j, (name, r) in enumerate(results.items()):
        for i, method in enumerate(methods):
            ax = axes[i, j]
            d = r.distances[r.distances["method"] == method]
            m = r.summary["methods"].get(method)
            if d.empty or m is None:
                ax.axis("off")
                continue
            centres = d["distance"]
            width = float(centres.iloc[1] - centres.iloc[0])
            for col, colour in (("true", "tab:green"), ("false", "tab:red")):
                share = d[col] / max(d[col].sum(), 1)
                ax.bar(centres, share, width=width, color=colour, alpha=0.55, label=f"{col} matches")
                mean = float((centres * d[col]).sum() / max(d[col].sum(), 1))
                ax.axvline(mean, color=colour, lw=1.2)
            ax.set_title(f"{m['label']}\n{r.label}: gap of means {m['distance gap']:.3f}", fontsize=8)
            ax.set_yticks([])
    for ax in axes[-1]:
        ax.set_xlabel("L2 distance")
    fig.suptitle(title, fontsize=10)
    legend_below(fig, *axes[0, 0].get_legend_handles_labels(), ncol=2)
    return fig


def figure7(results: dict[str, PairResults], methods: list[str], title: str) -> plt.Figure:
    """Precision-recall curves of the top-1 decisions (recall over correct decisions), the recall at 100%
    precision starred on each curve. Colours: the method's family, in shades for several members; each pair's
    legend (with the method's AP and R@100%P there, and the seed where several CAEs share a label) under its own axes."""
    fig, axes = plt.subplots(1, len(results), figsize=(4.6 * len(results), 4.0), squeeze=False, sharey=True)
    first = next(iter(results.values())).summary["methods"]
    info = {m: first[m] for m in methods if m in first}
    fam = {m: family(x["kind"], x["group"]) for m, x in info.items()}
    members = {}
    for m in info:
        members.setdefault(fam[m], []).append(m)
    colour = {m: family_colour(x["kind"], x["group"], members[fam[m]].index(m), len(members[fam[m]]))
              for m, x in info.items()}
    shared = pd.Series([x["label"] for x in info.values()]).value_counts()  # the seeds of one CAE share a label
    for ax, (name, r) in zip(axes[0], results.items()):
        for method in methods:
            d = r.pr[r.pr["method"] == method]
            m = r.summary["methods"].get(method)
            if d.empty or m is None:
                continue
            c = colour.get(method, family_colour(m["kind"], m["group"]))
            seed = f" seed {m['seed']}" if shared.get(m["label"], 0) > 1 and m.get("seed") is not None else ""
            ax.plot(d["recall"], d["precision"], c=c, lw=1.3,
                    label=f"{m['label']}{seed}: AP {m['AP']:.3f}, R@100%P {m['R@100%P']:.3f}")
            ax.plot([m["R@100%P"]], [1.0], marker="*", ms=9, c=c, ls="none")
        ax.set_xlabel("recall (of correct top-1 decisions)")
        ax.set_title(f"{r.label} (star: recall at 100% precision)", fontsize=8)
        ax.set_xlim(0, 1.02)
        ax.set_ylim(0, 1.05)
    axes[0, 0].set_ylabel("precision")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    for ax in axes[0]:
        ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1, frameon=False)
    return fig


def figure1(r: PairResults, method: str, pair: EvalPair, n: int, title: str) -> plt.Figure:
    """Queries (left) and their top retrievals by `method`, green when correct, red when not; the images as the
    backbone saw them before its resize (degraded where the dataset is, `data.Degradation`)."""
    ret = r.retrievals[r.retrievals["method"] == method]
    queries = list(dict.fromkeys(ret["query"]))
    picks = [queries[int(i)] for i in np.linspace(0, len(queries) - 1, min(n, len(queries)))]
    k = int(ret["rank"].max())
    fig, axes = plt.subplots(len(picks), k + 1, figsize=(2.2 * (k + 1), 1.8 * len(picks)), squeeze=False)
    for i, q in enumerate(picks):
        axes[i, 0].imshow(read_image(q, pair.query.image_format, pair.query.degrade))
        axes[i, 0].set_title("query", fontsize=8)
        for _, row in ret[ret["query"] == q].sort_values("rank").iterrows():
            ax = axes[i, int(row["rank"])]
            ax.imshow(read_image(row["database"], pair.database.image_format, pair.database.degrade))
            colour = "tab:green" if row["correct"] else "tab:red"
            for side in ax.spines.values():
                side.set_edgecolor(colour)
                side.set_linewidth(3)
            ax.set_title(f"#{int(row['rank'])} cos {row['similarity']:.2f}", fontsize=7, color=colour)
        for ax in axes[i]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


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


def weights_identities(results: dict[str, PairResults]) -> dict[str, str]:
    """backbone -> the identity of its weights (e.g. `folder:<name>:sha256=...`), as the evaluation recorded it."""
    return {b: w for r in results.values() for b, w in r.summary.get("weights", {}).items()}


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


def top1(r: PairResults, method: str) -> tuple[np.ndarray, np.ndarray]:
    """A method's top-1 decision per query of a pair (correct?, cosine similarity), in query order: from the
    per-query file at full float32 precision, or from the retrievals of results saved before it (6 digits)."""
    fc = r.first_correct
    if fc is not None and "top1_similarity" in fc:
        t = fc[fc["method"] == method]
        return t["top1_correct"].to_numpy(bool), t["top1_similarity"].to_numpy(np.float64)
    t = r.retrievals[(r.retrievals["method"] == method) & (r.retrievals["rank"] == 1)]
    return t["correct"].to_numpy(bool), t["similarity"].to_numpy(np.float64)


RIVAL_FAMILY = ("pca", "pca_whiten", "pca_whiten_reg")  # the PCA family a CAE is compared with


def validation_sources(results: dict[str, PairResults]) -> dict[str, str]:
    """pair -> the pair whose validation queries choose its rivals: its own, or for a pair without validation
    queries (an evaluation-only dataset) the first pair that has them (the training dataset's); pairs of results
    saved without validation are left out (no rival is chosen for them)."""
    own = [n for n, r in results.items() if r.validation is not None]
    return {n: (n if n in own else own[0]) for n in results if own}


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
        largest = all(caes[m]["dim"] <= x["dim"] for m in peers if caes[m]["group"].endswith("_c1") and widths(caes[m]) == widths(x))
        out += [(a, b, "c1 against c2") for b in peers
                if largest and caes[b]["group"].endswith("_c2") and widths(caes[b]) == widths(x)]
    return out


def comparisons(results: dict[str, PairResults], ablation_pair: str | None = None) -> pd.DataFrame:
    """Paired tests on the same queries, per pair: every CAE (each seed) against the raw map of its backbone,
    against NetVLAD and against its PCA rival (`pca_rival`: chosen on validation queries); and, for the claims,
    the 1024-d c1 CAE against the 4096-d one on every pair and c1 against c2 on `ablation_pair`. R@1 and AP:
    paired block bootstrap of the difference (the pair's block plan; 95% interval, two-sided p); the exact McNemar
    test of R@1 beside it, which assumes independent queries (secondary)."""
    from . import stats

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
