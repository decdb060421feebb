"""Issue 45: the published 4096-d OursA (seed 43) of docs/results/real_alexnet, used as a user would, from a
fresh clone: `caevpr describe` of Gardens Point day_right and night_right and `caevpr match` against the
dataset's own ground truth give the R@1 the run published for that seed on that pair (the published weights
are rounded to float16: within one query of 200), and `caevpr export`'s ONNX graph gives the same
descriptors under ONNX Runtime (cosine >= 0.9999 per image, the same nearest database image).

The real ImageNet AlexNet (../shared/weights) and the images (../shared/data) are read in place; the model
folder is the committed one, as `caevpr publish` wrote it."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from caevpr.release import compact
from caevpr.release import descriptor_files
from caevpr.release import modelcard
from caevpr.release.onnx import INPUT, OUTPUT, prepare, session
from conftest import ROOT, shared, shared_weights

pytestmark = pytest.mark.real_data

MODEL = ROOT / "docs/results/real_alexnet/models/alexnet_caffenet_128-128-128_c1_s43"
LABEL = "dbDayRight vs. qNightRight"  # the pair day_right__night_right, as its test.json names it
TRAVERSALS = ("day_right", "night_right")


def caevpr(*args) -> subprocess.CompletedProcess:
    """The command a user types, from the repository's root (the card names the weights as ../shared/...)."""
    out = subprocess.run([sys.executable, "-m", "caevpr", *map(str, args)], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def gardens_point() -> Path:
    shared_weights("alexnet_imagenet_uoguelph")
    return shared("gardens_point_walking")


@pytest.fixture(scope="module")
def described(gardens_point, scratch) -> dict[str, Path]:
    out = scratch("descriptors")
    files = {t: out / f"{t}.npy" for t in TRAVERSALS}
    for t, f in files.items():
        caevpr("describe", "--model", MODEL, gardens_point / t, "--out", f)
    return files


def test_the_published_model_folder_is_compact_and_complete():
    card = modelcard.read(MODEL)
    assert (card.backbone, card.d1, card.d2, card.d3, card.variant, card.seed, card.dim) == \
        ("alexnet_caffenet", 128, 128, 128, "c1", 43, 4096)
    assert sorted(p.name for p in MODEL.iterdir()) == sorted([modelcard.CARD, compact.COMPACT, compact.TEST_METRICS])
    assert (MODEL / compact.COMPACT).stat().st_size < 5e6  # float16 weights, no optimiser state


def test_describe_and_match_give_the_published_recall_on_gardens_point(described, gardens_point):
    published = json.loads((MODEL / compact.TEST_METRICS).read_text())[LABEL]["R@1"]
    out = caevpr("match", "--database", described["day_right"], "--queries", described["night_right"],
                 "--truth", gardens_point / "ground_truth_vprbench.npy")
    found = re.search(r"\(200 queries\): R@1 ([0-9.]+)", out.stderr)
    assert found, out.stderr
    print(f"R@1 {found[1]} from the published float16 weights; the run published {published}")
    assert abs(float(found[1]) - published) <= 1 / 200 + 1e-9


def test_the_onnx_export_gives_the_same_descriptors_and_matches(described, gardens_point, scratch):
    graph = scratch("onnx") / "ours_a.onnx"
    caevpr("export", "--model", MODEL, "--onnx", graph)
    card, ort = modelcard.read(MODEL), session(graph)
    onnx, torch_path = {}, {}
    for t in TRAVERSALS:
        torch_path[t] = descriptor_files.load(described[t]).vectors
        images = sorted((gardens_point / t).glob("*.jpg"))
        assert [p.name for p in images] == descriptor_files.load(described[t]).names  # the same images, in the same order
        onnx[t] = np.concatenate([ort.run([OUTPUT], {INPUT: prepare(images[i:i + 25], card)})[0]
                                  for i in range(0, len(images), 25)])
        cosine = (onnx[t] * torch_path[t]).sum(1)
        print(f"{t}: cosine of ONNX Runtime's descriptors with caevpr describe's: min {cosine.min():.7f}")
        assert cosine.min() >= 0.9999
    top1 = {name: (d["night_right"] @ d["day_right"].T).argmax(1) for name, d in (("onnx", onnx), ("torch", torch_path))}
    assert (top1["onnx"] == top1["torch"]).all()
