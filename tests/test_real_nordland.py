"""The pipeline, features to report, on a stretch of the real Nordland line (../shared/data/nordland_trimmed).

The dataset is read in place: the test's dataset folder holds only symbolic links to a subset of its
frames. Small enough for CI on 2 cores (a few minutes), and the results must be real: every metric
present, and Recall@1 of the raw map and of the CAE far above chance."""
import json

import pandas as pd
import pytest

from conftest import copy_repo, dvc, nordland_subset

pytestmark = [pytest.mark.pipeline, pytest.mark.real_data]

FRAMES = range(10, 4010, 10)  # the first 400 frames of each season (about 67 minutes of the journey)
PAIR = "summer__winter"
CONFIG = "efficientnet_lite0_32-32-16_c1_s43"


@pytest.fixture(scope="module")
def repo(scratch):
    subset = nordland_subset(scratch("nordland_subset"), FRAMES)

    def small(p):
        p["data"]["root"] = str(subset)
        p["features"].update(height=256, width=320, batch_size=16)  # lite0: a 16x20 map
        p["train"].update(d1=[32], d2=[32], d3=[16], epochs=12, eval_every=4)
        p["evaluate"].update(pca_dims=[64], pooling=["gem"])

    repo = copy_repo(scratch("repo"), small, "configs/nordland.yaml")
    log = dvc(repo, "repro")  # the whole pipeline: the demo stage only leaves a note (data.root is not the town)
    rendered = (repo / "reports/00_demo.ipynb").read_text()
    assert "Running stage 'demo'" in log and "rendering demo town" not in rendered and "'rendered': False" in rendered
    return repo


def test_real_nordland_pipeline_gives_real_results(repo):
    split = pd.read_csv(repo / "data/split/split.csv")
    assert len(split) == 2 * len(FRAMES) and set(split["region"]) >= {"train", "val", "test"}
    scores = json.loads((repo / f"reports/eval/{PAIR}/metrics.json").read_text())
    methods = scores["methods"]
    raw, cae = methods["raw efficientnet_lite0"], methods["cae efficientnet_lite0 32-32-16_c1_s43"]
    for m in methods.values():
        assert {"AP", "R@1", "R@5", "R@10", "R@20"} <= set(m) and all(0 <= m[k] <= 1 for k in ("AP", "R@1", "R@5"))
    chance = 5 / len(FRAMES)  # a 5-frame window among the summer frames
    assert raw["R@1"] > 10 * chance and cae["R@1"] > 10 * chance, (raw["R@1"], cae["R@1"], chance)
    flat = json.loads((repo / f"reports/metrics/eval_{PAIR}.json").read_text())
    assert any("R@1" in k for k in json.dumps(flat).split('"'))
    train = json.loads((repo / f"reports/metrics/train_{CONFIG}.json").read_text())
    assert train["epochs"] == 12
    table3 = (repo / "reports/tables/table3_results.md").read_text()
    assert "dbSummer vs. qWinter" in table3 or PAIR in table3
    vs = pd.read_csv(repo / "reports/tables/paper_vs_run.csv")
    assert (vs["dataset"] == "Nordland").any()
    for f in ("fig5_ap_vs_dimension", "fig6_distance_distributions", "fig7_precision_recall", "fig4_route_split"):
        assert (repo / f"reports/figures/{f}.png").stat().st_size > 10_000
    assert (repo / "reports/06_report.html").is_file() and (repo / "reports/index.html").is_file()
    assert [p.name for p in (repo / "data/demo").iterdir()] == ["NOT_RENDERED.txt"]  # no town rendered for nothing
