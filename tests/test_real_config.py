"""configs/real.yaml end to end, in miniature, through `dvc repro`: the real ImageNet AlexNet (../shared/weights)
on real Nordland and Gardens Point Walking (../shared/data), both read in place.

The miniature changes only what it must: the first 200 frames of each Nordland season (linked in place, so
the training region is 100 frames), the CAE widths (16, with d3 16, 4, 1 and 64; c2's 2) and 2 epochs, 2
colour-jittered copies instead of 4, and one PCA dimension below the rank of so few training maps. Everything
else is the configuration's: AlexNet at the paper's 480x640, all 200 places of the three Gardens Point
traversals as an evaluation-only dataset and again as 64x32 grey thumbnails, the eight pairs (Nordland's with
and without its tunnel frames), three seeds of the main CAE, the other sizes and c2 through `train.extra`, the
authors' recipe (batch 128, colour jitter) through `train.recipes`, every baseline and every measured cause of
`report.differences`.
At 480x640 the raw conv5 must find day_right vs night_right as the direct measurement in
../shared/weights/README.md does (0.660; random weights about 0.1)."""
import json

import pandas as pd
import pytest
import yaml

from conftest import ROOT, copy_repo, dvc, nordland_subset, shared, shared_weights

pytestmark = [pytest.mark.pipeline, pytest.mark.real_data]

REAL = yaml.safe_load((ROOT / "configs/real.yaml").read_text())
FRAMES = range(10, 2010, 10)  # the first 200 frames of each season
BACKBONE = "alexnet_caffenet"
PAIRS = ["summer@region__winter", "summer__winter", "summer@region__winter@lit", "day_left__night_right",
         "day_right__night_right", "day_left__day_right", "day_left_64x32__night_right_64x32", "day_right_64x32__night_right_64x32"]
SMALL = {128: 16, 32: 4, 12: 2, 8: 1, 512: 64}  # d3: the configuration's -> the miniature's


def _small(extra: dict) -> dict:
    return {**extra, "d1": 16, "d2": 16, "d3": SMALL[extra["d3"]]}


def _small_name(method: str) -> str:
    """A method of report.differences with the miniature's widths (128-128-32 -> 16-16-4)."""
    for d3, small in SMALL.items():
        method = method.replace(f"128-128-{d3}_", f"16-16-{small}_")
    return method


@pytest.fixture(scope="module")
def repo(scratch):
    shared("gardens_point_walking")
    shared_weights("alexnet_imagenet_uoguelph")
    subset = nordland_subset(scratch("nordland_subset"), FRAMES)

    def miniature(p):
        p["data"]["root"] = str(subset)
        for d in p["data"]["test_datasets"]:
            d["root"] = str(ROOT / d["root"])  # the copy lives elsewhere: the same ../shared folders
        for b in p["features"]["backbones"]:
            b["weights"] = str(ROOT / b["weights"])
        p["train"].update(d1=[16], d2=[16], d3=[16, 4], epochs=2, eval_every=1)
        p["train"]["extra"] = [_small(e) for e in p["train"]["extra"]]
        p["train"]["recipes"] = [{**_small(r), "epochs": 2} for r in p["train"]["recipes"]]  # batch 128 kept: 2 batches
        p["features"]["jitter_copies"] = 2
        p["evaluate"]["pca_dims"] = [64]
        for d in p["report"]["differences"]:
            for side in ("a", "b"):
                d[side]["method"] = _small_name(d[side]["method"])

    repo = copy_repo(scratch("repo"), miniature, "configs/real.yaml")
    log = dvc(repo, "repro")
    for stage in ("split", "features", "baselines", "report", f"train@{BACKBONE}-16-16-16-c1-43",
                  f"train@{BACKBONE}-16-16-4-c1-43", *(f"train_extra@{i}" for i in range(5)),
                  *(f"train_recipe@{i}" for i in range(len(REAL["train"]["recipes"]))),
                  *(f"evaluate@{i}" for i in range(len(PAIRS)))):
        assert f"Running stage '{stage}'" in log, stage
    return repo


def scores(repo, pair: str) -> dict:
    return json.loads((repo / f"reports/eval/{pair}/metrics.json").read_text())


def test_the_real_alexnet_finds_gardens_point_by_night(repo):
    r1 = {p: scores(repo, p)["methods"][f"raw {BACKBONE}"]["R@1"] for p in PAIRS}
    assert r1["day_right__night_right"] >= 0.6, r1  # random weights: about 0.1
    assert r1["day_left__day_right"] >= 0.5, r1
    # Nordland, 200 summer frames: chance is 5/200 (a 5-frame window). The full run's fp32 maps of the same frames
    # give 0.10-0.16 on the last 65-80 winter frames (the test region is about 70): a weak signal at this size.
    # 0.07 needs 5 of 70 right, which chance reaches with p = 0.03 (2x chance, 4 of 70: p = 0.10), with 2 to spare
    assert r1["summer__winter"] >= 0.07, r1
    assert scores(repo, "day_right__night_right")["queries"] == 200


def test_gardens_point_is_evaluation_only_and_nordland_trains(repo):
    split = pd.read_csv(repo / "data/split/split.csv")
    gardens = split[split["traversal"].isin(["day_left", "day_right", "night_right"])]
    assert len(gardens) == 600 and set(gardens["region"]) == {"test"}
    nordland = split[split["traversal"].isin(["summer", "winter"])]
    assert set(nordland["region"]) >= {"train", "val", "test"}
    t1 = pd.read_csv(repo / "reports/tables/table1_datasets.csv")
    assert {"dbDayLeft vs. qNightRight", "dbDayRight vs. qNightRight", "dbDayLeft vs. qDayRight"} <= set(t1["Dataset"])
    card = json.loads((repo / f"data/models/{BACKBONE}_16-16-16_c1_s44/model.json").read_text())
    assert card["training"]["maps"] == int((nordland["region"] == "train").sum())


def test_the_weights_identity_is_in_the_store_the_model_card_and_the_landing_page(repo):
    index = json.loads((repo / f"data/features/{BACKBONE}-480x640/night_right/index.json").read_text())
    identity = index["weights"]
    assert identity.startswith("folder:alexnet_imagenet_uoguelph:sha256=") and index["preprocess"].endswith(" mean")
    assert tuple(index["shape"][1:]) == (256, 28, 38)
    card = json.loads((repo / f"data/models/{BACKBONE}_16-16-16_c1_s43/model.json").read_text())
    assert card["weights_identity"] == identity
    assert identity in (repo / "reports/index.html").read_text()
    assert scores(repo, "summer__winter")["weights"] == {BACKBONE: identity}


def test_every_cae_of_the_configuration_is_scored_and_the_claims_can_be_tested(repo):
    methods = scores(repo, "day_left__night_right")["methods"]
    caes = sorted(m for m in methods if m.startswith("cae "))
    assert caes == sorted(f"cae {BACKBONE} {c}" for c in (
        "16-16-16_c1_s43", "16-16-16_c1_s44", "16-16-16_c1_s45", "16-16-4_c1_s43", "16-16-2_c2_s43", "16-16-1_c1_s43",
        "16-16-64_c1_s43", "16-16-16_c1_authors_s43", "16-16-16_c1_authors_s44", "16-16-16_c1_authors_s45"))
    t3 = pd.read_csv(repo / "reports/tables/table3_results.csv")
    main = t3[t3["Method"].str.startswith("OursA 16-16-16 c1 (")]
    assert len(main) == len(PAIRS) and (main["seeds"] == 3).all(), main
    whitened = t3[t3["Method"].str.startswith("OursA 16-16-16 c1 + whitening")]  # its codes whitened, three seeds too
    assert len(whitened) == len(PAIRS) and (whitened["seeds"] == 3).all(), whitened
    claims = pd.read_csv(repo / "reports/tables/claims.csv").set_index("claim")
    assert claims.loc["The c1 encoder beats c2 (Table 2)", "verdict"] != "cannot be tested here"
    assert not claims["evidence"].str.contains("stand-in backbone").any()
    vs = pd.read_csv(repo / "reports/tables/paper_vs_run.csv")
    alexnet = vs[(vs["dataset"] == "Nordland") & (vs["method"] == "AlexNet")]  # OursA's is 128-128-128: not in a miniature
    assert len(alexnet) == 4 and alexnet["this run"].notna().all() and alexnet["note"].str.contains(BACKBONE).all(), alexnet


def test_every_cause_of_a_difference_from_the_paper_is_measured(repo):
    """report.differences: thumbnails (Gardens Point full against degraded, the same 200 places), the database size
    (the same queries against 1/2.5 of the frames), the tunnel frames (a subset of the queries), the recipe and the
    dimension (two CAEs on one pair), each with an interval around its difference."""
    t = pd.read_csv(repo / "reports/tables/differences.csv")
    assert len(t) == len(REAL["report"]["differences"])
    assert set(t["cause"]) == {"database size", "tunnel frames", "thumbnails", "recipe", "dimension"}
    assert (t[t["cause"] == "thumbnails"]["queries (A / B)"] == "200 / 200").all()
    tunnel = t[t["cause"] == "tunnel frames"]["queries (A / B)"].str.split(" / ", expand=True).astype(int)
    assert (tunnel[1] <= tunnel[0]).all()
    for _, row in t.iterrows():
        value, low, high = map(float, row["ΔR@1 [95%]"].replace("[", "").replace("]", "").replace(",", "").split())
        assert low <= value <= high and value == pytest.approx(row["R@1 B"] - row["R@1 A"], abs=2e-3), row
    recipe = t[t["cause"] == "recipe"].iloc[0]  # three seeds of each recipe, each side drawing its own
    assert "mean of 3 seeds" in recipe["A"] and "mean of 3 seeds" in recipe["B"] and "authors" in recipe["B"], recipe
    thumbs = json.loads((repo / f"data/features/{BACKBONE}-480x640/night_right_64x32/index.json").read_text())
    assert thumbs["degrade"] == "grayscale 64x32"


def test_the_dimensions_capped_at_the_rank_are_one_file_on_disk(repo):
    """Every PCA dimension above the rank of the 100 training maps is the same fit (a 480x640 AlexNet one is
    ~230 MB): one file under several names (baselines.same_fit), not copies of it, which filled a CI disk."""
    from caevpr.models.pca import PCAModel

    files = sorted((repo / "data/baselines" / BACKBONE).glob("pca-*.npz"))
    dims = {f: PCAModel.load(f).dim for f in files}  # each file read once
    by_components: dict[int, set[int]] = {}
    for f in files:
        by_components.setdefault(dims[f], set()).add(f.stat().st_ino)
    capped = [f for f in files if dims[f] == max(by_components)]
    assert len(capped) >= 3, [f.name for f in files]  # 16-16-16, 16-16-4 and 16-16-64 codes are longer than the rank
    assert all(len(inodes) == 1 for inodes in by_components.values()), by_components
    assert len({f.stat().st_ino for f in files}) == len(by_components)
