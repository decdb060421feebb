"""The landing page (reports/index.html) and the notebook runner's tidying of rendered notebooks."""
import json
from html.parser import HTMLParser
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import nbformat
import numpy as np
import pandas as pd
import pytest

from caevpr.report import landing
from caevpr.run import notebook
from caevpr.report import figures
from caevpr.report import output

matplotlib.use("Agg", force=True)  # tests only: notebooks keep their inline backend


class Links(HTMLParser):
    """Every href/src of a page, and the text of its table cells."""

    def __init__(self):
        super().__init__()
        self.links, self.cells, self._in_cell = [], [], False

    def handle_starttag(self, tag, attrs):
        self.links += [v for k, v in attrs if k in ("href", "src")]
        if tag in ("td", "th"):
            self._in_cell = True
            self.cells.append("")
        if tag == "b" and self._in_cell:
            self.cells[-1] += "<b>"

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self._in_cell = False

    def handle_data(self, data):
        if self._in_cell:
            self.cells[-1] += data


def _reports(root: Path) -> pd.DataFrame:
    """A reports/ folder as a run leaves it: tables, a plot and a photo figure, notebooks, provenance."""
    t3 = pd.DataFrame({"Dataset": ["dbA vs. qB"] * 2, "Method": ["raw (8-d)", "OursE 8-8-4 c1 (4-d)"],
                       "AP": ["0.412", "**0.733**"], "R@1": ["**0.500**", "0.250"], "note": ["", ""]})
    output.save_table(t3, root / "tables/table3_results", "Table 3: a caption naming the dataset.")
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    fig.suptitle("Figure 5: AP against dimension. demo town")
    output.save_figure(fig, root / "figures/fig5_ap_vs_dimension")
    photo = figures.image_grid({"q": [np.full((24, 32, 3), 0.5)]})
    photo.suptitle("Figure 1: examples")
    output.save_figure(photo, root / "figures/fig1_examples", photo=True)
    for name in ("00_demo", "05_evaluate_a__b"):
        (root / f"{name}.html").write_text("<html></html>")
        (root / f"{name}.ipynb").write_text("{}")
    (root / "06_report.ipynb").write_text("{}")  # its .html is written after the page
    (root / "metrics").mkdir()
    (root / "metrics/eval_a__b.json").write_text("{}")
    (root / "provenance").mkdir()
    for name, cpu in (("02_features", "CPU X"), ("03_train", "CPU X"), ("05_evaluate", "CPU Y")):
        (root / f"provenance/{name}.json").write_text(json.dumps({"cpu": cpu, "torch threads": 2, "cuda device": None}))
    return t3


def test_the_landing_page_shows_what_ran_the_tables_and_the_figures_and_its_links_resolve(tmp_path):
    t3 = _reports(tmp_path)
    info = landing.RunInfo(dataset="data/demo (synthetic town)", backbones={"efficientnet_lite0": "imagenet"},
                           input_size="480x640", epochs=[15], train_maps=[548], commit="commit abc1234 (2026-12-16)",
                           machines=landing.machines(tmp_path / "provenance"), made="2026-12-16", note="a smoke test",
                           precision=["fp32"])
    landing.write(tmp_path / "index.html", info, {"Table 3: results": ("table3_results", t3)}, tmp_path)
    page = (tmp_path / "index.html").read_text()
    parsed = Links()
    parsed.feed(page)
    for field in ("data/demo (synthetic town)", "efficientnet_lite0 (imagenet)", "480x640", "15 epochs on 548 training maps (fp32)",
                  "commit abc1234", "CPU X, 2 threads; CPU Y, 2 threads", "a smoke test", "Table 3: a caption naming the dataset."):
        assert field in page, field
    assert "<b>0.733" in parsed.cells and "<b>0.500" in parsed.cells and "0.412" in parsed.cells  # bold kept, not raw **
    assert "**" not in page
    assert {"figures/fig5_ap_vs_dimension.png", "figures/fig1_examples.jpg", "figures/fig5_ap_vs_dimension.pdf",
            "05_evaluate_a__b.html", "06_report.html", "tables/table3_results.csv", "metrics/eval_a__b.json"} <= set(parsed.links)
    assert "Figure 5: AP against dimension. demo town" in page and "Figure 1: examples" in page  # titles from the files
    missing = [link for link in parsed.links if not (tmp_path / link).exists() and link != "06_report.html"]
    assert not missing
    assert "base64" not in page and len(page) < 20_000  # figures linked, never embedded


def test_a_photo_figure_is_one_jpeg_with_its_title(tmp_path):
    fig = figures.image_grid({"a": [np.random.default_rng(0).random((48, 64, 3))] * 2})
    fig.suptitle("Figure 1: dbNight vs. qSnow of robotcar (urban)")
    assert output.save_figure(fig, tmp_path / "f", photo=True) == [tmp_path / "f.jpg"]
    assert output.figure_title(tmp_path / "f.jpg") == "Figure 1: dbNight vs. qSnow of robotcar (urban)"
    assert output.show_photo(fig).format == "jpeg"


def test_rendered_notebooks_keep_a_progress_bars_last_state_as_plain_text():
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("", outputs=[
        nbformat.v4.new_output("stream", name="stdout", text="\rstep:   0%|   | 0/3\rstep:  33%|#  | 1/3"),
        nbformat.v4.new_output("stream", name="stdout", text="\rstep: 100%|###| 3/3\n"),
        nbformat.v4.new_output("stream", name="stderr", text="\r        \r"),  # a bar with leave=False
    ])]
    notebook.tidy(nb)
    assert [o.text for o in nb.cells[0].outputs] == ["step: 100%|###| 3/3\n"]


def test_the_repository_root_is_found_from_the_notebooks_folder(tmp_path):
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "notebooks").mkdir()
    assert notebook.repository_root(tmp_path / "notebooks") == tmp_path.resolve()
    (tmp_path / "inner" / "notebooks").mkdir(parents=True)
    (tmp_path / "inner" / "dvc.yaml").write_text("stages: {}\n")
    assert notebook.repository_root(tmp_path / "inner" / "notebooks") == (tmp_path / "inner").resolve()  # the nearest


def test_a_notebook_opened_outside_a_repository_says_so(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if notebook.repository_root(tmp_path) is not None:
        pytest.skip(f"{tmp_path} lies inside a repository: there is no outside to open the notebook in")
    try:
        notebook.setup()
    except FileNotFoundError as e:
        assert "no dvc.yaml" in str(e) and str(tmp_path.resolve()) in str(e)
    else:
        raise AssertionError("setup() outside a repository must stop")
    assert Path.cwd() == tmp_path.resolve()


def test_paper_vs_run_is_shown_one_row_per_dataset_and_method():
    vs = pd.DataFrame([{"dataset": "Nordland", "method": m, "metric": k, "paper": p, "this run": r, "difference": None,
                        "note": f"note {m}"} for m, p, r in (("AlexNet", 0.9, 0.5), ("OursA (4096d)", 0.95, None))
                       for k in ("AP", "R@1")])
    wide = landing.paper_vs_run_wide(vs)
    assert list(wide.columns) == ["dataset", "method", "AP paper", "AP run", "R@1 paper", "R@1 run", "note"]
    assert len(wide) == 2 and wide.loc[0, "R@1 run"] == 0.5 and pd.isna(wide.loc[1, "AP run"])
    assert "<td class='num'>–</td>" in landing.table_html(wide)  # a missing run value reads as a dash
