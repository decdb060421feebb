"""configs/paper.yaml end to end, in miniature, through `dvc repro` in a temporary copy of the repository.

The test loads the paper's configuration and changes only what a miniature must: the dataset roots (to
fixtures written in each exact on-disk layout), the input resolution, the image counts, the epochs, the
batch size and the `d3` list (two values). AlexNet's weights are a MatConvNet SimpleNN file in the layout of
`imagenet-caffe-alex.mat` (random values: the real file cannot be downloaded offline). Everything else is the
paper's: the five RobotCar runs by their names in the SDK layout (the demo
town rendered at 96x72 and driven five times under the runs' conditions), Nordland (frames of the real
../shared/data copy, linked in place) and UACampus (a `gt.mat` fixture) as evaluation-only datasets, the six
pairs of Table 1, VGG16 and AlexNet, c1 and c2, PCA to 256/1024/4096, and NetVLAD from a checkpoint in
OpenIBL's key layout (random values) that also gives VGG16 its weights, as the paper's OursV.
The same runs in the authors' layout (`robotcar_authors`, regions from `pr_dataset.csv`) go through split
and train."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import scipy.io
import torch
import torchvision
import yaml

from caevpr.models import backbones as B
from caevpr.datasets import registry
from caevpr.datasets import town
from caevpr.config import params
from caevpr.datasets import split
from caevpr.datasets.images import read_image
from caevpr.datasets.robotcar import AUTHORS_CSV, IMAGE_DIR
from conftest import ROOT, copy_repo, dvc, shared, smooth_rgb
from test_alexnet_weights import write_simplenn
from caevpr.report import output

pytestmark = [pytest.mark.pipeline, pytest.mark.real_data]

PAPER = yaml.safe_load((ROOT / "configs/paper.yaml").read_text())
RUNS = {t["name"]: t["condition"] for t in PAPER["data"]["traversals"]}
LOOK = {"sun/cloud": "sun_cloud", "night": "night", "autumn": "autumn", "snow": "snow"}  # demo conditions
NORDLAND_FRAMES = range(10, 410, 10)  # 40 real frames per season
CAMPUS = 24  # UACampus places (at least 20: Recall@20)
TABLE1 = ["dbSummer vs. qWinter", "dbNight vs. qDay", "dbNight vs. qAutumn", "dbNight vs. qSnow",
          "dbSunCloud vs. qSnow", "dbSunCloud vs. qAutumn"]  # the paper's Table 1, in configs/paper.yaml's order
D3 = [8, 128]
BACKBONES = ("alexnet_matconvnet", "vgg16")
CONFIGS = [f"{b}-128-128-{d3}-{v}-43" for b in BACKBONES for d3 in D3 for v in ("c1", "c2")]


@pytest.fixture(scope="module")
def world(scratch) -> Path:
    return make_world(scratch("datasets"), shared("nordland_trimmed"))


def make_world(root: Path, nordland: Path | None) -> Path:
    """Every dataset of the paper's configuration under `root`, in its layout, and the NetVLAD checkpoint.
    `nordland`: the real frames to link in place; None writes smooth random frames of their size and names
    instead (bench/miniature.py, which times this miniature where ../shared is not beside the repository)."""
    spec = params.DemoParams(seed=7, blocks=5, block_m=60.0, street_m=14.0, route_m=600.0, frame_m=10.0,
                             width=96, height=72, gps_noise_m=1.5,
                             traversals=[{"name": n, "condition": LOOK[c]} for n, c in RUNS.items()])
    town.generate(spec, root / "robotcar")
    _authors_layout(root / "robotcar", root / "robotcar_authors")
    rng = np.random.default_rng(5)
    for season in ("summer", "winter"):
        (root / "nordland" / season).mkdir(parents=True)
        for n in NORDLAND_FRAMES:
            frame = root / "nordland" / season / f"images-{n:05d}.png"
            if nordland is None:
                cv2.imwrite(str(frame), smooth_rgb(rng, 32, 64))  # 64x32, 3 channels: as the real frames
            else:
                frame.symlink_to(nordland / season / frame.name)
    _uacampus(root / "uacampus")
    (root / "weights").mkdir()
    torch.manual_seed(0)
    vgg = torchvision.models.vgg16(weights=None).features[:29].state_dict()
    torch.save({"state_dict": {**{f"module.base_model.base.{k}": v for k, v in vgg.items()},  # OpenIBL's layout
                               "module.net_vlad.centroids": torch.randn(64, 512),
                               "module.net_vlad.conv.weight": torch.randn(64, 512, 1, 1)}, "epoch": 5},
               root / "weights" / "vgg16_netvlad_pitts30k.pth")
    write_simplenn(root / "weights" / "imagenet-caffe-alex.mat", B.load_backbone("alexnet_matconvnet", B.RANDOM).trunk)
    return root


def _uacampus(root: Path) -> None:
    """database/images (night), query/images (day), gt.mat: query i matches database i-1..i+1."""
    rng = np.random.default_rng(3)
    places = [smooth_rgb(rng, 120, 160) for _ in range(CAMPUS)]
    for folder, look in (("database/images", lambda im: im // 3), ("query/images", lambda im: im)):
        (root / folder).mkdir(parents=True)
        for i, im in enumerate(places):
            noisy = np.clip(look(im).astype(int) + rng.integers(-12, 12, im.shape), 0, 255).astype(np.uint8)
            cv2.imwrite(str(root / folder / f"{i:04d}.jpg"), noisy[:, :, ::-1])
    gt = np.abs(np.subtract.outer(np.arange(CAMPUS), np.arange(CAMPUS))) <= 1
    scipy.io.savemat(root / "gt.mat", {"GT": gt.astype(np.uint8)})


def _authors_layout(sdk: Path, out: Path) -> None:
    """The same runs as the authors distribute them: RGB JPEGs and pr_dataset.csv with their regions (1 test,
    2 train, 3 val; made here by this project's own split, buffer images left out)."""
    data = params.DataParams(kind="robotcar_sdk", root=str(sdk), traversals=[{"name": n, "condition": c} for n, c in RUNS.items()])
    travs = registry.open_dataset(data, check_images=False).traversals
    regions = split.assign_regions_by_position(travs, travs[0], params.Shares(train=0.7, val=0.1, test=0.2), 30.0)
    code = {"test": 1, "train": 2, "val": 3}
    for t in travs:
        keep = regions[t.name] != split.BUFFER
        (out / t.name / IMAGE_DIR).mkdir(parents=True)
        for path, ts in zip(np.asarray(t.images)[keep], t.timestamps[keep]):
            cv2.imwrite(str(out / t.name / IMAGE_DIR / f"{ts}.jpg"), read_image(path, t.image_format)[:, :, ::-1])
        pd.DataFrame({"timestamps": t.timestamps[keep], "x": t.positions[keep, 0], "y": t.positions[keep, 1],
                      "degree": 0.0, "dataset_type": [code[r] for r in regions[t.name][keep]]}).to_csv(
            out / t.name / AUTHORS_CSV, index=False)


def _miniature(world: Path, kind: str = "robotcar_sdk", robotcar: str = "robotcar"):
    """What a miniature of configs/paper.yaml must change, and nothing else."""
    def edit(p):
        p["data"].update(kind=kind, root=str(world / robotcar))
        for d in p["data"]["test_datasets"]:
            d["root"] = str(world / Path(d["root"]).name)
        checkpoint = str(world / "weights" / "vgg16_netvlad_pitts30k.pth")
        p["features"].update(height=288, width=192)  # VGG16 18x12 and AlexNet 16x10 maps: the CAE's smallest grids
        p["features"]["backbones"] = [{"name": "alexnet_matconvnet", "weights": str(world / "weights" / "imagenet-caffe-alex.mat")},
                                      {"name": "vgg16", "weights": checkpoint}]
        p["evaluate"]["netvlad"] = checkpoint
        p["train"].update(d3=D3, epochs=2, batch_size=32)
    return edit


@pytest.fixture(scope="module")
def repo(world, scratch):
    repo = copy_repo(scratch("repo"), _miniature(world), "configs/paper.yaml")
    check = subprocess.run([sys.executable, "-m", "caevpr", "config", "params.yaml", "--check"], cwd=repo,
                           capture_output=True, text=True)
    assert check.returncode == 0 and "every dataset and weights file is in place" in check.stdout, check.stderr
    log = dvc(repo, "repro", "report")  # every stage but the demo town, which this configuration does not read
    for stage in ("split", "features", "baselines", "report", *(f"train@{c}" for c in CONFIGS),
                  *(f"evaluate@{i}" for i in range(6))):
        assert f"Running stage '{stage}'" in log, stage
    return repo


def test_table1_lists_the_papers_six_pairs_with_their_counts(repo):
    t1 = pd.read_csv(repo / "reports/tables/table1_datasets.csv")
    test = t1[t1["Queries from"] == "test"].set_index("Dataset")
    assert list(test.index) == TABLE1
    assert test.loc["dbSummer vs. qWinter", "Reference"] == f"{len(NORDLAND_FRAMES)} (summer)"
    assert test.loc["dbSummer vs. qWinter", "Query"] == f"{len(NORDLAND_FRAMES)} (winter)"
    assert test.loc["dbNight vs. qDay", "Reference"] == f"{CAMPUS} (night)" and test.loc["dbNight vs. qDay", "Query"] == f"{CAMPUS} (day)"
    assert test.loc["dbNight vs. qDay", "Environment"] == "campus" and test.loc["dbSummer vs. qWinter", "Environment"] == "train journey"
    for label in TABLE1[2:]:
        db, q = (int(test.loc[label, c].split(" ")[0]) for c in ("Reference", "Query"))
        assert db > 40 and q > 5, (label, db, q)
    caption = (repo / "reports/tables/table1_datasets.md").read_text().splitlines()[0]
    assert all(name in caption for name in ("robotcar (urban)", "nordland (train journey)", "uacampus (campus)")), caption


def test_table2_has_c1_and_c2_for_both_backbones(repo):
    t2 = pd.read_csv(repo / "reports/tables/table2_ablation.csv")
    assert sorted(zip(t2["backbone"], t2["variant"], t2["d3"])) == sorted(
        (b, v, d3) for b in BACKBONES for v in ("c1", "c2") for d3 in D3)
    assert t2["R@1"].between(0, 1).all()


def test_table3_has_every_method_for_every_pair_and_netvlad_is_computed(repo):
    t3 = pd.read_csv(repo / "reports/tables/table3_results.csv")
    assert list(dict.fromkeys(t3["Dataset"])) == TABLE1
    methods = t3.groupby("Dataset")["Method"].apply(frozenset)
    assert methods.nunique() == 1, methods  # the same methods on every pair
    every = next(iter(methods))
    for b in BACKBONES:
        assert any(m.startswith(f"{b} raw") for m in every) and any(m.startswith(f"{b} PCA-whitened") for m in every)
        ours = [m for m in every if m.startswith(f"Ours{b[0].upper()} 128-128-")]
        assert sum("+ whitening" not in m for m in ours) == 4  # c1 and c2 at two sizes
        assert sum("+ whitening" in m for m in ours) >= 2  # each c1 CAE's codes whitened (evaluate.whiten_caes)
    netvlad = t3[t3["Method"].str.contains("NetVLAD")]
    assert len(netvlad) == 6 and netvlad[["AP", "R@1", "R@5", "R@10"]].notna().all().all(), netvlad
    assert t3[["AP", "R@1", "R@5", "R@10"]].apply(lambda c: c.between(0, 1)).all().all()
    scores = json.loads((repo / "reports/eval/summer__winter/metrics.json").read_text())
    assert any(m.startswith("netvlad vgg16") for m in scores["methods"]) and not scores["not available"]
    assert not t3.duplicated(["Dataset", "Method"]).any()  # PCAs capped to the same dimension appear once


def test_paper_vs_run_has_a_run_value_in_every_cell(repo):
    vs = pd.read_csv(repo / "reports/tables/paper_vs_run.csv")
    assert set(vs["dataset"]) == set(PAPER["report"]["paper_datasets"].values())
    assert vs["this run"].notna().all(), vs[vs["this run"].isna()]
    ours = vs[vs["method"] == "OursV (4096d)"]["note"].iloc[0]
    assert "128-128-128 c1" in ours and "4096-d at the paper's 480x640" in ours


def test_figures_exist_and_name_the_datasets_they_show(repo):
    every = ("robotcar (urban)", "nordland (train journey)", "uacampus (campus)")
    for name in ("fig4_route_split", "fig5_ap_vs_dimension", "fig6_distance_distributions", "fig7_precision_recall"):
        title = output.figure_title(repo / f"reports/figures/{name}.png")
        assert all(d in title for d in every), (name, title)
        assert (repo / f"reports/figures/{name}.pdf").stat().st_size > 10_000
    title = output.figure_title(repo / "reports/figures/fig1_examples.jpg")
    assert "dbNight vs. qSnow" in title and "robotcar (urban)" in title, title
    assert "figures/fig1_examples.jpg" in (repo / "reports/index.html").read_text()


EVALUATION_ONLY = [t["name"] for d in PAPER["data"]["test_datasets"] for t in d["traversals"]]  # Nordland, UACampus


@pytest.fixture(scope="module")
def authors_repo(world, repo, scratch):
    """The same runs in the authors' layout through split and two CAEs. Nordland's and UACampus's stores are
    the paper miniature's (the same files, weights and settings): the features stage finds them complete and
    computes only the RobotCar runs' (JPEGs here, so other images)."""
    authors = copy_repo(scratch("authors"), _miniature(world, "robotcar_authors", "robotcar_authors"),
                        "configs/paper.yaml")
    for store in (repo / "data/features").glob("*/*"):
        if store.name in EVALUATION_ONLY:
            shutil.copytree(store, authors / store.relative_to(repo))
    log = dvc(authors, "repro", "train@alexnet_matconvnet-128-128-8-c2-43", "train@vgg16-128-128-128-c1-43")
    assert "Running stage 'split'" in log and "Running stage 'features'" in log
    return authors


def test_the_authors_layout_gives_the_split_its_regions_and_trains(authors_repo, world):
    rendered = (authors_repo / "reports/01_split.ipynb").read_text()
    assert "regions given by the dataset" in rendered
    s = split.load(authors_repo / "data/split")
    for name in RUNS:
        csv = pd.read_csv(world / "robotcar_authors" / name / AUTHORS_CSV)
        want = csv["dataset_type"].map({1: "test", 2: "train", 3: "val"}).to_numpy()
        assert list(s.regions[name]) == list(want), name
    assert set(s.regions["summer"]) == {"test"}  # Nordland stays evaluation-only
    features = (authors_repo / "reports/02_features.ipynb").read_text()
    for backbone in BACKBONES:
        for name in EVALUATION_ONLY:  # the paper miniature's stores, taken as they are
            assert f"reusing complete store data/features/{backbone}-288x192/{name}" in features, (backbone, name)
        assert f"reusing complete store data/features/{backbone}-288x192/{next(iter(RUNS))}" not in features
    for config, dim_at_least in (("alexnet_matconvnet_128-128-8_c2_s43", 8), ("vgg16_128-128-128_c1_s43", 128)):
        summary = json.loads((authors_repo / f"reports/metrics/train_{config}.json").read_text())
        assert summary["epochs"] == 2 and summary["dim"] >= dim_at_least and 0 <= summary["val_r1"] <= 1
