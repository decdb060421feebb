"""The paper's Figures 1, 5, 6 and 7, drawn from the saved results of the evaluation: example matches, AP
against descriptor dimension, the distributions of L2 distances, and precision-recall of the top-1 decisions."""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..datasets.images import read_image
from ..datasets.traversal import EvalPair
from ..methods import registry
from .claims import headline
from .colours import family, family_colour
from .figures import LINE_STYLES, legend_below
from .pair_results import PairResults
from .tables import over_seeds

SWEPT = registry.kinds("swept")  # kinds drawn as a line over their own dimensions in Figure 5


def _styles(s: pd.DataFrame) -> dict[str, str]:
    """A line style per backbone (the colour is the family's)."""
    return {b: LINE_STYLES[i % len(LINE_STYLES)] for i, b in enumerate(dict.fromkeys(s["backbone"]))}


def figure5(results: dict[str, PairResults], title: str) -> plt.Figure:
    """AP against descriptor dimension, as the paper's Figure 5: one line per family and backbone over its
    own dimensions (each CAE variant's sweep, PCA, PCA-whitening, random projection), with 95% intervals over
    queries as error bars (when saved) and, for several seeds, the CAE's range over seeds shaded; the methods
    of one size (the raw map, the poolings, NetVLAD) as horizontal reference lines. Colours: registry.colour."""
    s = over_seeds(results)
    style = _styles(s)
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.6), squeeze=False, sharey=True)
    for ax, (name, r) in zip(axes[0], results.items()):
        one_size = s["kind"].map(lambda k: k not in SWEPT and not registry.is_trained(k))  # a CAE's whitened codes:
        here = s[(s["pair"] == name) & (s["kind"].isin(SWEPT) | one_size)].copy()  # beyond the paper, Table 3 has them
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
    handles = {}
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
    backbone saw them before its resize (degraded where the dataset is, `traversal.Degradation`)."""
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


def figure6_methods(available: list[registry.Method], backbones: list[str]) -> list[str]:
    """Figure 6's methods: per backbone its raw map and its headline CAE (claims.headline)."""
    shown = []
    for b in backbones:
        shown += [m.name for m in available if m.backbone == b and m.kind == "raw"]
        caes = [m for m in available if m.backbone == b and m.kind == "cae"]
        shown += [headline(caes).name] if caes else []
    return shown


def figure7_methods(available: list[registry.Method]) -> list[str]:
    """Figure 7's methods: those of the kinds their families draw there (`Family.in_pr_figure`)."""
    return [m.name for m in available if m.kind in registry.kinds("in_pr_figure")]


def figure1_method(available: list[registry.Method]) -> registry.Method:
    """Whose retrievals Figure 1 shows: the headline CAE, else the first method."""
    return headline([m for m in available if m.kind == "cae"]) or available[0]
