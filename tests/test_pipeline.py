"""`dvc repro` end to end on a tiny demo town, in a temporary copy of the repository."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import torch
import yaml

from caevpr.store import checkpoints as T
from caevpr.config.command import pipeline_outputs, strays
from conftest import copy_repo, dvc

pytestmark = pytest.mark.pipeline


@pytest.fixture(scope="module")
def repo(scratch):
    def tiny(p):
        p["demo"].update(blocks=5, block_m=60.0, route_m=600.0, frame_m=10.0, width=96, height=72)
        p["features"].update(height=256, width=192, batch_size=8)  # lite0: a 16x12 map, the CAE's smallest grid family
        p["train"].update(d1=[8], d2=[8], d3=[4], epochs=2, batch_size=16, eval_every=1)

    return copy_repo(scratch("repo"), tiny)


STAGES = ("demo", "split", "features", "train@efficientnet_lite0-8-8-4-c1-43", "baselines", "evaluate@0", "evaluate@3", "report")
STORE = "data/features/efficientnet_lite0-256x192"
CONFIG = "efficientnet_lite0_8-8-4_c1_s43"


@pytest.fixture(scope="module")
def log(repo) -> str:
    """The terminal output (captured) of the first `dvc repro` in the copy."""
    return dvc(repo, "repro")


def test_repro_runs_every_stage_then_is_a_no_op(repo, log):
    for stage in STAGES:
        assert f"Running stage '{stage}'" in log
    for f in ("reports/00_demo.ipynb", "reports/00_demo.html", "reports/01_split.html",
              "reports/figures/fig4_route_split.png", "reports/figures/fig4_route_split.pdf",
              "reports/tables/table1_datasets.md", "data/split/split.csv", "data/split/pairs.json",
              "reports/02_features.html", f"{STORE}/night/maps.npy", f"{STORE}/night/index.json",
              f"reports/03_train_{CONFIG}.html", f"reports/figures/train_{CONFIG}.png", f"reports/train/{CONFIG}.csv",
              f"data/models/{CONFIG}/last.pt", f"data/models/{CONFIG}/best.pt", f"data/models/{CONFIG}/whitening.npz",
              "data/baselines/efficientnet_lite0/pca-256.npz", "reports/eval/night__snow/metrics.json",
              "reports/plots/night__snow/pr.csv", "reports/tables/validation_curves.csv", "reports/metrics/eval_night__snow.json",
              "reports/06_report.html",
              "reports/tables/table2_ablation.md", "reports/tables/table3_results.md",
              "reports/figures/fig1_examples.jpg", "reports/index.html",
              *[f"reports/figures/{f}.{ext}" for f in ("fig5_ap_vs_dimension", "fig6_distance_distributions",
                                                       "fig7_precision_recall") for ext in ("png", "pdf")]):
        assert (repo / f).is_file(), f
    assert "dbNight vs. qSnow" in (repo / "reports/tables/table1_datasets.md").read_text()
    assert "PCA-fitted" not in log  # every evaluate stage loads the whitening the train stage made (methods/cae_whiten.py, code_whitening)
    assert json.loads((repo / STORE / "snow/index.json").read_text())["shape"][1:] == [112, 16, 12]
    summary = json.loads((repo / f"reports/metrics/train_{CONFIG}.json").read_text())
    assert summary["epochs"] == 2 and summary["dim"] == 4 * 1 * 1 and 0 <= summary["val_r1"] <= 1
    shown = dvc(repo, "metrics", "show")
    assert f"train_{CONFIG}.json" in shown and "val_r1" in shown and "eval_night__snow.json" in shown
    scores = json.loads((repo / "reports/eval/night__snow/metrics.json").read_text())
    assert {"raw efficientnet_lite0", "gem efficientnet_lite0", "pca_whiten efficientnet_lite0 256",
            "cae efficientnet_lite0 8-8-4_c1_s43"} <= set(scores["methods"])
    assert all(0 <= m["R@1"] <= m["R@5"] <= m["R@10"] <= 1 for m in scores["methods"].values())
    assert "not available: needs a Pitts30k NetVLAD checkpoint" in json.dumps(scores["not available"])
    assert "OursE 8-8-4 c1 (4-d)" in (repo / "reports/tables/table3_results.md").read_text()
    again = dvc(repo, "repro")
    assert "Running stage" not in again and "up to date" in again
    # what the terminal showed while the stages ran (captured, so a log: one line per update)
    assert "IPKernelApp" not in log and "WARNING" not in log
    for line in (rf"{CONFIG} epoch 2/2: train loss \d\.\d{{4}}, val loss \d\.\d{{4}}, val R@1 \d\.\d{{3}}, \d+ s, ETA 0 min",
                 r"efficientnet_lite0 snow: (\d+)/\1 img \[[0-9:]+<00:00, +[0-9.]+ ?img/s\]",  # a store's last line
                 r"baselines efficientnet_lite0: pca-256 fitted, \d+ components of \d+ training maps",
                 r"evaluate night__snow: OursE 8-8-4 c1 \(4-d\): R@1 \d\.\d{3}, AP \d\.\d{3}"):
        assert re.search(line, log), (line, log[-3000:])


def test_the_run_ends_with_a_summary_that_also_heads_the_landing_page(repo, log):
    """Per pair the headline CAE's, the raw map's and the PCA rival's R@1 and AP with intervals as the evaluation
    saved them (reports/tables/headline.md the same), the claims' verdicts as the claims table has them, and where the results are."""
    import html

    summary = log[log.index("Summary (R@1"):].splitlines()
    summary = summary[:next(i for i, line in enumerate(summary) if line.startswith("All tables")) + 1]
    saved = json.loads((repo / "reports/eval/night__snow/metrics.json").read_text())["methods"]
    cae, raw = saved["cae efficientnet_lite0 8-8-4_c1_s43"], saved["raw efficientnet_lite0"]
    start = summary.index("  dbNight vs. qSnow:")
    block = summary[start + 1:start + 4]  # the CAE, the raw map and the PCA rival, one line each
    for m, line in zip((cae, raw), block):
        assert line.split() == [*m["label"].split(), *(x for k in ("R@1", "AP") for x in (
            k, f"{m[k]:.3f}", f"[{m[k + ' low']:.3f},", f"{m[k + ' high']:.3f}]"))]
    claims = pd.read_csv(repo / "reports/tables/claims.csv")
    for verdict, claim in zip(claims["verdict"], claims["claim"]):
        assert any(x.split() == [*verdict.split(), *claim.split()] for x in summary), claim
    assert summary[-1].endswith("reports/index.html")
    page = (repo / "reports/index.html").read_text()
    shown = page[page.index("<pre class='summary'>") + len("<pre class='summary'>"):page.index("</pre>")]
    assert html.unescape(shown).splitlines() == summary
    assert page.index("<h2>Summary</h2>") < page.index("Table 3")
    headline = pd.read_csv(repo / "reports/tables/headline.csv", keep_default_na=False)
    night = headline[headline["Dataset"] == "dbNight vs. qSnow"]
    assert list(night["method"]) == [line.split("  R@1")[0].strip() for line in block]
    assert list(night["R@1 [95%]"].iloc[:2]) == [f"{m['R@1']:.3f} [{m['R@1 low']:.3f}, {m['R@1 high']:.3f}]" for m in (cae, raw)]
    assert (night["paper R@1"] == "").all()  # the synthetic town is none of the paper's datasets


def test_rendered_notebooks_carry_no_warning_box_and_no_machine_paths(repo):
    rendered = sorted((repo / "reports").glob("*.ipynb"))
    assert len(rendered) >= len(STAGES)
    for nb in rendered:
        text = nb.read_text()
        assert "TqdmWarning" not in text and "IProgress" not in text, nb.name
        assert str(repo) not in text and sys.prefix not in text and str(Path.home()) + "/" not in text, nb.name
        stderr = [o for c in json.loads(text)["cells"] for o in c.get("outputs", []) if o.get("name") == "stderr"]
        assert not stderr, (nb.name, stderr[:2])
        assert " epoch 1/2: train loss" not in text and "evaluate night__snow:" not in text, nb.name  # terminal only
    features = json.loads((repo / "reports/02_features.ipynb").read_text())
    bars = [o["text"] for c in features["cells"] for o in c.get("outputs", []) if o.get("name") == "stdout"]
    assert any("100%" in "".join(t) and "\r" not in "".join(t) for t in bars)  # the bars' last state, as text


def test_dvc_plots_show_needs_no_cdn_with_the_projects_template(repo, tmp_path):
    """environment/plots_template.py inlines vega, vega-lite and vega-embed; DVC's own page loads them from a CDN."""
    import subprocess

    template = tmp_path / "plots_template.html"
    subprocess.run([sys.executable, str(repo / "environment/plots_template.py"), str(template)], check=True)
    dvc(repo, "plots", "show", "--html-template", str(template), "-o", str(tmp_path / "plots"))
    page = (tmp_path / "plots/index.html").read_text()
    assert "<script src=" not in page and "cdn.jsdelivr" not in page
    assert "window.vegaEmbed=" in page and page.count("vegaEmbed('#") >= 3  # the bundle, and charts that call it
    default = tmp_path / "default"
    dvc(repo, "plots", "show", "-o", str(default))
    assert "cdn.jsdelivr.net/npm/vega" in (default / "index.html").read_text()  # what the template replaces


def test_dvc_plots_show_draws_one_chart_per_pair_and_one_of_every_validation_curve(repo, log):
    """Every method's PR curve in one chart per pair (.dvc/plots/by_method.json colours by method), and the
    validation Recall@1 of every CAE configuration in one chart; besides them only the figures (images)."""
    import subprocess

    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    out = subprocess.run([sys.executable, "-m", "dvc", "plots", "show", "--json"], cwd=repo, env=env,
                         capture_output=True, text=True, check=True)
    shown = json.loads(out.stdout)["data"]
    charts = [k for k in shown if not k.endswith((".png", ".jpg"))]
    pairs = [f"{p['database']}__{p['query']}" for p in yaml.safe_load((repo / "params.yaml").read_text())["split"]["pairs"]]
    assert sorted(charts) == sorted([f"reports/plots/{p}/pr.csv" for p in pairs] + ["reports/tables/validation_curves.csv"])
    methods = json.loads((repo / "reports/eval/night__snow/metrics.json").read_text())["methods"]
    spec = shown["reports/plots/night__snow/pr.csv"][0]["content"]
    assert spec["encoding"]["color"]["field"] == "method"
    curve_labels = {m["label"] + (f" seed {m['seed']}" if m["kind"] in ("cae", "cae_whiten") else "") for m in methods.values()}
    # one curve per trained CAE (and its whitened codes), not per group
    assert {d["method"] for d in spec["data"]["values"]} == curve_labels
    curves = shown["reports/tables/validation_curves.csv"][0]["content"]["data"]["values"]
    assert {d["configuration"] for d in curves} == {CONFIG} and {float(d["epoch"]) for d in curves} == {0, 1, 2}


def test_caevpr_describe_gives_the_evaluations_descriptors_and_match_its_recall(repo, tmp_path):
    """`caevpr describe` on the images of a test pair, from the image files, through the model card alone:
    the same descriptors as the evaluation stage computes from the feature store, and `caevpr match` on them
    the same R@1 as the report; `caevpr info` shows the card and the saved test metrics."""
    import subprocess

    import h5py
    import numpy as np

    from caevpr.methods import registry
    from caevpr.store import features
    from caevpr.config import params
    from caevpr.datasets import split

    P = params.load(repo / "params.yaml")
    s = split.load(repo / "data/split")
    pair = s.pair("night", "snow", "test")
    lists = {}
    for role, trav in (("database", pair.database), ("queries", pair.query)):
        lists[role] = tmp_path / f"{role}_images.txt"  # not <out>.txt: describe writes the names there
        lists[role].write_text("".join(f"{repo / img}\n" for img in trav.images))
    def run(*a):
        return subprocess.run([sys.executable, "-m", "caevpr", *a], cwd=repo, capture_output=True, text=True)

    for role, ext in (("database", "npy"), ("queries", "npy"), ("queries", "h5")):
        out = run("describe", "--model", f"data/models/{CONFIG}", str(lists[role]), "--out", str(tmp_path / f"{role}.{ext}"))
        assert out.returncode == 0, out.stderr
    cae = next(m for m in registry.listed(P)[0] if m.kind == "cae" and m.config == CONFIG)
    ctx, _ = registry.load_context(P, [cae], repo / "data/features", repo / "data/baselines", repo / "data/models",
                                   features.store_names(s))
    for role, trav in (("database", pair.database), ("queries", pair.query)):
        want = registry.descriptors(cae, ctx, trav).values
        got = np.load(tmp_path / f"{role}.npy")
        assert got.shape == want.shape and np.abs(got - want).max() < 1e-5, role
    names = (tmp_path / "queries.txt").read_text().splitlines()  # the image list describe wrote beside queries.npy
    with h5py.File(tmp_path / "queries.h5", "r") as fd:  # hloc's layout: <name>/global_descriptor
        h5 = np.stack([fd[n]["global_descriptor"][()] for n in names])
    assert np.array_equal(h5, np.load(tmp_path / "queries.npy"))
    m = run("match", "--database", str(tmp_path / "database.npy"), "--queries", str(tmp_path / "queries.h5"),
            "--top", "5", "--out", str(tmp_path / "pairs.txt"), "--pair", "night__snow")
    assert m.returncode == 0, m.stderr
    saved = json.loads((repo / "reports/eval/night__snow/metrics.json").read_text())["methods"][cae.name]
    assert f"R@1 {saved['R@1']:.4f}" in m.stderr and f"R@5 {saved['R@5']:.4f}" in m.stderr, m.stderr
    assert len((tmp_path / "pairs.txt").read_text().splitlines()) == 5 * pair.n_queries
    info = json.loads(run("info", "--model", f"data/models/{CONFIG}").stdout)
    assert info["config"] == CONFIG and info["dim"] == cae.dim and info["weights"] == "imagenet"
    assert info["test"]["dbNight vs. qSnow"]["R@1"] == round(saved["R@1"], 4) and "R@1 low" in info["test"]["dbNight vs. qSnow"]


def test_restore_puts_the_committed_default_run_back_after_another_configuration_ran(repo):
    """Issue 45: another configuration's `dvc repro` rewrites params.yaml, dvc.lock, reports/ and data/;
    `caevpr config --restore` gives back the committed run, files and data alike."""
    git = ["git", "-c", "user.name=test", "-c", "user.email=test@example.com"]
    # the default run as the first `dvc repro` made it (the tests before only read it), committed as a default
    # run is; run here, before the tests that change the pipeline, so that nothing has to be recomputed first
    assert "up to date" in dvc(repo, "status") and not strays(repo, pipeline_outputs(repo))
    subprocess.run([*git, "add", "-A"], cwd=repo, check=True)
    subprocess.run([*git, "commit", "-q", "-m", "the default run"], cwd=repo, check=True)
    weights = repo / f"data/models/{CONFIG}" / T.LAST
    committed = weights.read_bytes()
    p = yaml.safe_load((repo / "params.yaml").read_text())
    p["train"].update(epochs=3, processes=1)  # another configuration
    (repo / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    dvc(repo, "repro", "train@efficientnet_lite0-8-8-4-c1-43")
    other = repo / "data/models/efficientnet_lite0_8-8-2_c1_s43"  # what a configuration with other CAEs leaves
    other.mkdir()
    (other / "state.pt").write_bytes(b"another run's checkpoint")
    (weights.parent / "notes.txt").write_text("a file another run added inside an output folder")
    changed = subprocess.run(["git", "status", "--porcelain"], cwd=repo, capture_output=True, text=True).stdout
    assert "params.yaml" in changed and "dvc.lock" in changed and "reports/" in changed
    assert weights.read_bytes() != committed
    out = subprocess.run([sys.executable, "-m", "caevpr", "config", "--restore"], cwd=repo, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert subprocess.run(["git", "status", "--porcelain"], cwd=repo, capture_output=True, text=True).stdout == ""
    assert weights.read_bytes() == committed
    assert not other.exists() and not (weights.parent / "notes.txt").exists()
    assert f"removed data/models/{other.name}" in out.stdout
    assert "up to date" in dvc(repo, "status")


def test_changing_a_split_parameter_reruns_the_split_and_what_follows_it(repo):
    """Up to the features stage (what follows it reruns by the same rule); then the parameter goes back and
    the split and its stores come out as before, so the later tests find every later stage up to date."""
    original = (repo / "params.yaml").read_text()
    p = yaml.safe_load(original)
    p["split"]["buffer_m"] = 27.0
    (repo / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    log = dvc(repo, "repro", "features")
    assert "Running stage 'split'" in log and "Running stage 'features'" in log
    assert "Running stage 'demo'" not in log
    (repo / "params.yaml").write_text(original)
    dvc(repo, "repro", "features")
    assert "train@efficientnet_lite0-8-8-4-c1-43" not in dvc(repo, "status")  # the split and stores are as before


def test_an_experiment_with_another_d3_and_seed_trains_only_those_configurations(repo):
    """train.seeds: one CAE per seed of every configuration; Table 3 gives the mean over seeds, their range
    and the interval of that mean; the configurations already trained are not retrained."""
    log = dvc(repo, "exp", "run", "-S", "train.d3=[4,6]", "-S", "train.seeds=[43,44]")
    for new in ("8-8-6-c1-43", "8-8-6-c1-44", "8-8-4-c1-44"):
        assert f"Running stage 'train@efficientnet_lite0-{new}'" in log, new
    assert "Running stage 'report'" in log
    assert "Running stage 'train@efficientnet_lite0-8-8-4-c1-43'" not in log and "Running stage 'features'" not in log
    for seed in (43, 44):
        state = torch.load(repo / f"data/models/efficientnet_lite0_8-8-6_c1_s{seed}" / T.STATE, weights_only=True)
        assert state["identity"]["seed"] == seed
    a, b = (torch.load(repo / f"data/models/efficientnet_lite0_8-8-6_c1_s{s}" / T.LAST, weights_only=True)["model"]
            for s in (43, 44))
    assert any(not torch.equal(a[k], b[k]) for k in a)  # two seeds, two different CAEs
    t3 = pd.read_csv(repo / "reports/tables/table3_results.csv")
    ours = t3[t3["Method"] == "OursE 8-8-6 c1 (6-d)"]
    assert len(ours) == 4 and (ours["seeds"] == 2).all()  # one row per pair: the two seeds' mean
    assert (ours["R@1 min"] <= ours["R@1"]).all() and (ours["R@1"] <= ours["R@1 max"]).all()
    assert (ours["AP low"] <= ours["AP"]).all() and (ours["AP"] <= ours["AP high"]).all()
    assert "(seeds " in (repo / "reports/tables/table3_results.md").read_text()
    assert len(pd.read_csv(repo / "reports/tables/table2_ablation.csv")) == 2
    comparisons = pd.read_csv(repo / "reports/tables/comparisons.csv")
    assert set(comparisons["seed"]) == {43, 44}


def test_adding_a_backbone_computes_only_its_stores(repo):
    p = yaml.safe_load((repo / "params.yaml").read_text())
    p["features"]["backbones"].append({"name": "alexnet", "weights": "random"})
    (repo / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    log = dvc(repo, "repro", "features")
    assert "Running stage 'features'" in log and "Running stage 'split'" not in log
    assert (repo / "data/features/alexnet-256x192/night/maps.npy").is_file()
    status = dvc(repo, "status")
    assert "baselines:" in status and "train@" not in status  # its stores did not change; the baselines' did
    rendered = (repo / "reports/02_features.ipynb").read_text()
    for trav in ("sun_cloud", "night", "autumn", "snow"):
        assert f"reusing complete store {STORE}/{trav}" in rendered  # not recomputed


def test_a_stage_notebook_runs_from_the_notebooks_folder_as_in_jupyterlab(repo, tmp_path):
    """JupyterLab starts a kernel in notebooks/: the split notebook, run there cell by cell with its default
    parameters, finds params.yaml and gives the same split as under DVC."""
    import papermill as pm

    before = (repo / "data/split/split.csv").read_bytes()
    pm.execute_notebook(str(repo / "notebooks/01_split.ipynb"), str(tmp_path / "run.ipynb"), kernel_name="caevpr",
                        cwd=str(repo / "notebooks"), progress_bar=False)
    assert (repo / "data/split/split.csv").read_bytes() == before
    assert not (repo / "notebooks/data").exists() and not (repo / "notebooks/reports").exists()


def test_train_processes_2_makes_the_stage_train_under_torchrun(repo):
    """train.processes > 1: the train stage's notebook launches torchrun (2 gloo processes on the CPU),
    then reloads the finished run in its own process and reports it."""
    p = yaml.safe_load((repo / "params.yaml").read_text())
    p["train"].update(processes=2, d3=[4])
    (repo / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    log = dvc(repo, "repro", "train@efficientnet_lite0-8-8-4-c1-43")
    assert "Running stage 'train@efficientnet_lite0-8-8-4-c1-43'" in log  # processes is part of the run's identity
    state = torch.load(repo / f"data/models/{CONFIG}" / T.STATE, weights_only=True)
    assert state["identity"]["processes"] == 2 and state["epoch"] == 2
    assert "torch.distributed.run --standalone --nproc_per_node=2" in (repo / f"reports/03_train_{CONFIG}.ipynb").read_text()
    summary = json.loads((repo / f"reports/metrics/train_{CONFIG}.json").read_text())
    assert summary["epochs"] == 2 and 0 <= summary["val_r1"] <= 1


def test_strays_are_what_no_output_of_the_pipeline_holds(tmp_path):
    """restore's cleaning: only paths that no output holds go, and no output is touched."""
    outputs = {"data/split", "data/models/a", "reports/03_train_a.ipynb"}
    for f in ["data/split/x.csv", "data/models/a/last.pt", "data/models/b/last.pt", "data/stray.txt"]:
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("x")
    assert set(strays(tmp_path, outputs)) == {tmp_path / "data/models/b", tmp_path / "data/stray.txt"}
