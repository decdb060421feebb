"""`caevpr describe | match | info` on a small model folder made here (random backbone weights, a tiny CAE).

That the descriptors equal the evaluation stage's, and `match` gives the report's Recall@N, is checked on a
real pipeline run in test_pipeline.py."""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from caevpr import cli, modelcard
from caevpr import describe as D
from caevpr.cae import CAE, CAEConfig
from conftest import smooth_rgb

H, W, SHAPE = 256, 192, (112, 16, 12)  # EfficientNet-Lite0's map at 256x192


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("models") / "efficientnet_lite0_4-4-4_c1_s43"
    folder.mkdir()
    torch.manual_seed(0)
    cae = CAE(CAEConfig(SHAPE, 4, 4, 4, "c1"))
    torch.save({"config": {"d1": 4, "d2": 4, "d3": 4, "variant": "c1"}, "epoch": 1, "model": cae.state_dict()}, folder / "last.pt")
    modelcard.write(folder, modelcard.ModelCard(
        config=folder.name, backbone="efficientnet_lite0", weights="random", weights_identity="random:seed=0",
        preprocess="inception", height=H, width=W, precision="fp32", image_format="rgb", in_shape=SHAPE, d1=4, d2=4,
        d3=4, variant="c1", seed=43, dim=cae.dim, epochs=1, training={"maps": 0}, validation={}, commit="test"))
    return folder


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(0)
    for sub, n in (("db", 5), ("q", 3)):
        (root / sub).mkdir()
        for i in range(n):
            cv2.imwrite(str(root / sub / f"img{i + 1}.png"), smooth_rgb(rng, 120, 160)[:, :, ::-1])
    return root


def _run(capsys, *args) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_describe_writes_npy_h5_and_faiss_that_read_back_alike(model, images, tmp_path, capsys):
    for ext in ("npy", "h5", "faiss"):
        code, out, err = _run(capsys, "describe", "--model", model, images / "db", "--out", tmp_path / f"db.{ext}")
        assert code == 0, err
        assert f"5 descriptors of {modelcard.read(model).dim} dimensions" in out
    npy = D.load(tmp_path / "db.npy")
    assert npy.names == [f"img{i}.png" for i in range(1, 6)]  # natural order, relative to the common folder
    assert np.allclose(np.linalg.norm(npy.vectors, axis=1), 1, atol=1e-5)
    import h5py

    with h5py.File(tmp_path / "db.h5", "r") as fd:  # hloc: one group per image name, a global_descriptor in it
        assert sorted(fd) == npy.names
        assert np.array_equal(fd["img3.png"]["global_descriptor"][()], npy.vectors[2])
    assert np.allclose(D.load(tmp_path / "db.faiss").vectors, npy.vectors)
    assert not list(tmp_path.glob(".*partial*"))  # the chunks are removed once the file is complete


def test_a_killed_describe_resumes_from_its_saved_chunks(model, images, tmp_path):
    describer = D.Describer(model)
    imgs = D.gather([str(images / "db")])
    partial = tmp_path / ".out.partial"
    full = describer.describe(imgs, partial, chunk=2)
    (partial / "chunk-000001.npy").unlink()  # as if killed while the second chunk was computed
    first = np.load(partial / "chunk-000000.npy")
    np.save(partial / "chunk-000000.npy", first * 0 + 7)  # a marker: a resumed run must not recompute it
    again = describer.describe(imgs, partial, chunk=2)
    assert (again[:2] == 7).all() and np.allclose(again[2:], full[2:])
    assert np.allclose(describer.describe(imgs[:4], partial, chunk=2), full[:4])  # other images: starts over


def test_match_writes_hloc_pairs_and_refuses_descriptors_of_another_dimension(model, images, tmp_path, capsys):
    for sub in ("db", "q"):
        assert _run(capsys, "describe", "--model", model, images / sub, "--out", tmp_path / f"{sub}.npy")[0] == 0
    code, out, err = _run(capsys, "match", "--database", tmp_path / "db.npy", "--queries", tmp_path / "q.npy", "--top", 2,
                          "--out", tmp_path / "pairs.txt")
    assert code == 0, err
    pairs = [ln.split() for ln in (tmp_path / "pairs.txt").read_text().splitlines()]
    assert len(pairs) == 3 * 2 and {q for q, _ in pairs} == {"img1.png", "img2.png", "img3.png"}
    code, out, _ = _run(capsys, "match", "--database", tmp_path / "db.npy", "--queries", tmp_path / "q.npy", "--top", 1)
    assert len(out.splitlines()) == 3 and -1 <= float(out.split()[2]) <= 1
    np.save(tmp_path / "other.npy", np.ones((3, 7), np.float32))
    (tmp_path / "other.txt").write_text("a\nb\nc\n")
    code, _, err = _run(capsys, "match", "--database", tmp_path / "db.npy", "--queries", tmp_path / "other.npy")
    assert code == 2 and f"{tmp_path / 'other.npy'}: 7-d descriptors" in err and "db.npy holds 4-d" in err.replace(str(tmp_path) + "/", "")


def test_bad_input_stops_with_a_message_naming_it(model, images, tmp_path, capsys):
    code, _, err = _run(capsys, "describe", "--model", tmp_path / "nope", images / "db", "--out", tmp_path / "x.npy")
    assert code == 2 and f"{tmp_path / 'nope'}: no such model folder" in err
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\nnot an image")
    code, _, err = _run(capsys, "describe", "--model", model, broken, "--out", tmp_path / "x.npy")
    assert code == 2 and f"{broken / 'bad.png'}: cannot decode image" in err
    assert not (tmp_path / "x.npy").exists()
    code, _, err = _run(capsys, "describe", "--model", model, images / "db", "--out", tmp_path / "x.csv")
    assert code == 2 and "x.csv: unknown descriptor file type" in err
    code, _, err = _run(capsys, "describe", "--model", model, tmp_path / "missing.png", "--out", tmp_path / "x.npy")
    assert code == 2 and "missing.png: no such image, folder, list file or pattern" in err
    code, _, err = _run(capsys, "match", "--database", tmp_path / "none.h5", "--queries", tmp_path / "none.h5")
    assert code == 2 and "none.h5: no such descriptor file" in err


def test_describe_refuses_a_model_whose_backbone_weights_it_cannot_find(model, images, tmp_path, capsys):
    other = tmp_path / "other_model"
    other.mkdir()
    (other / "last.pt").write_bytes((model / "last.pt").read_bytes())
    card = modelcard.read(model)
    modelcard.write(other, replace(card, weights_identity="random:seed=5"))
    code, _, err = _run(capsys, "describe", "--model", other, images / "db", "--out", tmp_path / "x.npy")
    assert code == 2 and "made with weights random:seed=5" in err and "gives random:seed=0" in err
    modelcard.write(other, replace(card, weights=str(tmp_path / "vgg16_weights.pth")))
    code, _, err = _run(capsys, "describe", "--model", other, images / "db", "--out", tmp_path / "x.npy")
    assert code == 2 and "vgg16_weights.pth" in err and "cannot be loaded here" in err and "--weights" in err


def test_info_shows_the_card_and_the_saved_test_metrics(model, tmp_path, capsys):
    pair = tmp_path / "eval/a__b"
    pair.mkdir(parents=True)
    method = modelcard.read(model).method
    (pair / "metrics.json").write_text(json.dumps({"label": "dbA vs. qB", "methods": {
        method: {"R@1": 0.5, "R@1 low": 0.4, "R@1 high": 0.6, "AP": 0.25, "label": "x"}}}))
    code, out, _ = _run(capsys, "info", "--model", model, "--eval", tmp_path / "eval")
    shown = json.loads(out)
    assert code == 0 and shown["backbone"] == "efficientnet_lite0" and shown["dim"] == modelcard.read(model).dim
    assert shown["test"] == {"dbA vs. qB": {"R@1": 0.5, "R@1 low": 0.4, "R@1 high": 0.6, "AP": 0.25}}
    code, out, _ = _run(capsys, "info", "--model", model, "--eval", tmp_path / "none")
    assert "no saved evaluation of cae efficientnet_lite0 4-4-4_c1_s43" in json.loads(out)["test"]
