"""`degrade:` on a dataset (issue 44): its images turned into what the Nordland copy here is (grayscale, 64x32), then
resized to the backbone's input as every image is; part of the feature store's identity.

The miniature runs `dvc repro` on a frame-numbered dataset of synthetic photographs written here, listed three
times: as it is (the training dataset), degraded by the option (an evaluation-only copy, the same files), and
degraded by hand (the same images grayed and shrunk with OpenCV, written as PNG: lossless, so the bytes the
option makes are the bytes on disk)."""
import json

import cv2
import numpy as np
import pytest

from caevpr.store import features as F
from caevpr.datasets import split as S
from caevpr.datasets.traversal import Degradation, Traversal
from caevpr.datasets.images import degraded, read_image
from caevpr.config.params import ParamsError, parse
from conftest import ROOT, copy_repo, dvc, smooth_rgb

import yaml

THUMB = Degradation(64, 32)
FRAMES = 40


def test_a_degraded_image_is_the_luma_in_three_channels_shrunk_by_area():
    rgb = smooth_rgb(np.random.default_rng(0), 96, 128)
    out = degraded(rgb, THUMB)
    assert out.shape == (32, 64, 3) and out.dtype == np.uint8
    assert (out[..., 0] == out[..., 1]).all() and (out[..., 1] == out[..., 2]).all()
    by_hand = cv2.resize(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (64, 32), interpolation=cv2.INTER_AREA)
    assert np.array_equal(out[..., 0], by_hand)
    colour = degraded(rgb, Degradation(64, 32, grayscale=False))
    assert colour.shape == (32, 64, 3) and not (colour[..., 0] == colour[..., 1]).all()
    assert Degradation.of_label(THUMB.label) == THUMB and THUMB.label == "grayscale 64x32"


def _params(**degrade) -> dict:
    """configs/real.yaml with its degraded Gardens Point entry (the last test dataset) degraded as given."""
    p = yaml.safe_load((ROOT / "configs/real.yaml").read_text())
    p["data"]["test_datasets"][-1]["degrade"] = degrade
    return p


def test_degrade_params_are_checked_and_name_the_key():
    P = parse(_params(width=64, height=32))
    assert P.data.test_datasets[-1].degrade.degradation() == THUMB and P.data.degrade is None
    assert P.data.test_datasets[0].degrade is None
    last = len(P.data.test_datasets) - 1
    with pytest.raises(ParamsError, match=rf"data\.test_datasets\.{last}\.degrade\.width"):
        parse(_params(width=2))
    with pytest.raises(ParamsError, match=r"degrade\.blur: unknown key"):
        parse(_params(blur=3))


def test_the_split_keeps_a_traversals_degradation_and_writes_no_column_without_one(tmp_path):
    plain = Traversal("a", "day", ("a/0.png", "a/1.png"), frames=np.arange(2))
    thumb = Traversal("b", "day", ("a/0.png", "a/1.png"), frames=np.arange(2), degrade=THUMB)
    regions = {"a": np.array(["test"] * 2, dtype=object), "b": np.array(["test"] * 2, dtype=object)}
    S.save(S.Split({"a": plain}, {"a": regions["a"]}, []), tmp_path / "plain")
    assert "degrade" not in (tmp_path / "plain" / S.SPLIT_CSV).read_text().splitlines()[0]
    S.save(S.Split({"a": plain, "b": thumb}, regions, []), tmp_path / "both")
    back = S.load(tmp_path / "both")
    assert back.traversals["a"].degrade is None and back.traversals["b"].degrade == THUMB
    assert back.traversals["b"].subset([1]).degrade == THUMB


def _write(folder, images):
    folder.mkdir(parents=True)
    for i, rgb in enumerate(images):
        cv2.imwrite(str(folder / f"images-{10 * (i + 1):05d}.png"), np.ascontiguousarray(rgb[:, :, ::-1]))


@pytest.fixture(scope="module")
def repo(scratch):
    """`dvc repro` on a synthetic two-season dataset, as it is, degraded by the option and degraded by hand."""
    data = scratch("thumbs")
    rng = np.random.default_rng(3)
    places = [smooth_rgb(rng, 96, 128) for _ in range(FRAMES)]
    seasons = {"summer": places, "winter": [np.clip(p.astype(int) * 0.6 + rng.integers(0, 40, p.shape), 0, 255).astype(np.uint8)
                                            for p in places]}
    for season, images in seasons.items():
        _write(data / "full" / season, images)
        _write(data / "hand" / season, [degraded(x, THUMB) for x in images])

    def miniature(p):
        p["data"].update(kind="nordland", root=str(data / "full"), environment="synthetic line", traversals=[
            {"name": "summer", "condition": "summer"}, {"name": "winter", "condition": "winter"}])

        def copy(root, suffix, **extra):
            return {"kind": "nordland", "root": str(data / root), "environment": f"synthetic line, {suffix}", **extra,
                    "traversals": [{"name": f"{s}_{suffix}", "condition": s, "folder": s} for s in seasons]}

        p["data"]["test_datasets"] = [copy("full", "thumb", degrade={"width": 64, "height": 32, "grayscale": True}),
                                      copy("hand", "hand")]
        p["split"].update(reference=None, shares={"train": 0.5, "val": 0.2, "test": 0.3}, frame_gap=2, frame_window=1,
                          pairs=[{"database": "summer", "query": "winter"},
                                 {"database": "summer_thumb", "query": "winter_thumb"},
                                 {"database": "summer_hand", "query": "winter_hand"}])
        p["features"].update(height=256, width=192, batch_size=8, compile=False, fast=False,
                             backbones=[{"name": "efficientnet_lite0", "weights": "imagenet"}])
        p["train"].update(backbones=["efficientnet_lite0"], d1=[8], d2=[8], d3=[4], epochs=1, batch_size=8, eval_every=1,
                          seeds=[43], extra=[], recipes=[], fast=False)
        p["evaluate"]["pca_dims"] = [8]
        p["report"].update(ablation_pair="summer__winter", paper_datasets={})

    repo = copy_repo(scratch("repo"), miniature)
    dvc(repo, "repro")
    return repo


def _store(repo, name):
    return F.open_store(repo / "data/features/efficientnet_lite0-256x192" / name)


def test_a_degraded_store_says_so_and_differs_from_the_store_of_the_images_as_they_are(repo):
    full, thumb = _store(repo, "summer"), _store(repo, "summer_thumb")
    assert thumb.index["images"] == full.index["images"]  # the same files ...
    assert thumb.index["degrade"] == "grayscale 64x32" and "degrade" not in full.index  # ... and what was done to them
    ident = {k: v for k, v in thumb.index.items() if k != "degrade"}
    assert ident == {k: v for k, v in full.index.items()}  # nothing else differs
    assert not np.array_equal(thumb.read(np.arange(5)), full.read(np.arange(5)))


def test_the_degraded_maps_are_the_maps_of_images_degraded_by_hand(repo):
    thumb, hand = _store(repo, "winter_thumb"), _store(repo, "winter_hand")
    assert len(thumb) == len(hand) > 0
    assert np.array_equal(thumb.read(np.arange(len(thumb))), hand.read(np.arange(len(hand))))
    scores = {p: json.loads((repo / f"reports/eval/{p}/metrics.json").read_text())["methods"]["raw efficientnet_lite0"]
              for p in ("summer_thumb__winter_thumb", "summer_hand__winter_hand")}
    assert scores["summer_thumb__winter_thumb"] == scores["summer_hand__winter_hand"]


def test_figure1_and_the_split_show_the_degraded_images(repo):
    split = S.load(repo / "data/split")
    t = split.traversals["winter_thumb"]
    assert t.degrade == THUMB and split.traversals["winter"].degrade is None
    assert read_image(t.images[0], t.image_format, t.degrade).shape == (32, 64, 3)
