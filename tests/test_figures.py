"""The report's figures, drawn from the committed default run's saved results: Figure 5's lines per family,
one colour per family across figures, and no legend over any axes (matplotlib's bounding boxes)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.colors as mcolors  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from caevpr.methods import registry  # noqa: E402
from caevpr.report import colours, figures, pair_results, paper_figures
from caevpr.report import tables  # noqa: E402
from conftest import ROOT  # noqa: E402

PAIRS = ["night__autumn", "night__snow", "sun_cloud__autumn", "sun_cloud__snow"]


@pytest.fixture(scope="module")
def results():
    return pair_results.load(ROOT / "reports/eval", ROOT / "reports/plots", PAIRS)


def _lines(ax):
    """The labelled lines of an axes: plain lines, and the data line of each error-bar plot."""
    from matplotlib.container import ErrorbarContainer

    bars = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
    for c in bars:
        c.lines[0].set_label(c.get_label())
    return [line for line in ax.get_lines() if not line.get_label().startswith("_")]


def _same(c1, c2) -> bool:
    return np.allclose(mcolors.to_rgb(c1), mcolors.to_rgb(c2))


def test_figure5_draws_each_family_over_its_own_dimensions_and_single_sizes_as_reference_lines(results):
    fig = paper_figures.figure5(results, "test")
    scores = tables.over_seeds(results)
    for ax, pair in zip(fig.axes, PAIRS):
        here = scores[scores["pair"] == pair]
        lines = {line.get_label(): line for line in _lines(ax)}
        for kind in ("pca", "pca_whiten", "rp", "cae"):
            family = here[here["kind"] == kind]
            if family.empty:
                continue
            line = next(v for k, v in lines.items() if (k.startswith("OursE c1") if kind == "cae"
                                                        else k == family["label"].iloc[0].rsplit(" (", 1)[0]))
            assert list(line.get_xdata()) == sorted(family["dim"]), (pair, kind)
            assert np.allclose(line.get_ydata(), family.sort_values("dim")["AP"])
            assert _same(line.get_color(), colours.family_colour(kind))
        for _, row in here[here["kind"].isin(["raw", "gem", "max", "avg"])].iterrows():
            line = lines[f"{row['label']} (one size)"]
            assert np.allclose(line.get_ydata(), row["AP"]) and _same(line.get_color(), colours.family_colour(row["kind"]))
    assert len({registry.colour(k) for k in registry.kinds()}) == len(registry.kinds())


def test_figure7_colours_each_method_by_its_family(results):
    first = results[PAIRS[0]].summary["methods"]
    methods = [m for m, x in first.items() if x["kind"] in ("raw", "cae", "gem", "pca_whiten")]
    fig = paper_figures.figure7(results, methods, "test")
    for line in _lines(fig.axes[0]):
        if line.get_linestyle() == "None":
            continue  # the stars
        m = next(x for x in first.values() if line.get_label().startswith(x["label"] + ":"))
        base = np.array(mcolors.to_rgb(registry.colour(m["kind"], m["group"])))
        got = np.array(mcolors.to_rgb(line.get_color()))
        t = (got - base) / np.where(1 - base > 1e-9, 1 - base, 1)  # a shade: the base moved towards white
        assert np.allclose(t[1 - base > 1e-9], t[1 - base > 1e-9][0], atol=1e-6) and 0 <= t.max() <= 0.56, m["label"]


def test_figure7_names_the_seed_where_several_caes_share_a_label(results):
    """Three seeds of one CAE have one label in Table 3; in Figure 7's legend each curve says which seed it is."""
    import copy
    import dataclasses

    r = results[PAIRS[0]]
    summary = copy.deepcopy(r.summary)
    cae = next(m for m, x in summary["methods"].items() if x["kind"] == "cae")
    twin = cae.replace("_s43", "_s44")
    summary["methods"][twin] = dict(summary["methods"][cae], seed=44)
    pr = pd.concat([r.pr, r.pr[r.pr["method"] == cae].assign(method=twin)])
    two = {PAIRS[0]: dataclasses.replace(r, summary=summary, pr=pr)}
    raw = next(m for m, x in summary["methods"].items() if x["kind"] == "raw")
    fig = paper_figures.figure7(two, [raw, cae, twin], "test")
    labels = [line.get_label().split(":")[0] for line in _lines(fig.axes[0]) if line.get_linestyle() != "None"]
    label = summary["methods"][cae]["label"]
    assert labels == [summary["methods"][raw]["label"], f"{label} seed 43", f"{label} seed 44"]
    one = paper_figures.figure7({PAIRS[0]: r}, [raw, cae], "test")  # a single seed keeps its plain label
    assert label in [line.get_label().split(":")[0] for line in _lines(one.axes[0])]


def _figures(results):
    first = results[PAIRS[0]].summary["methods"]
    methods = list(first)
    history = pd.read_csv(ROOT / "reports/train/efficientnet_lite0_128-128-128_c1_s43.csv")
    return {
        "figure 5": paper_figures.figure5(results, "test"),
        "figure 6": paper_figures.figure6(results, [methods[0], methods[-1]], "test"),
        "figure 7": paper_figures.figure7(results, methods, "test"),  # every method: a dozen curves
        "training curves": figures.training_curves(history, "test", raw_r1=0.5),
    }


def test_no_legend_covers_any_axes(results):
    for name, fig in _figures(results).items():
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend())]
        assert legends, name
        for legend in legends:
            box = legend.get_window_extent(renderer)
            for ax in fig.axes:
                assert not box.overlaps(ax.get_window_extent(renderer)), (name, ax.get_title())
