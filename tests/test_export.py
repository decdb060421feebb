"""`caevpr export`: the whole descriptor as one ONNX graph, run by ONNX Runtime, against the PyTorch path
(`caevpr describe`, which reads the maps rounded to float16 as the pipeline stores them) on a small random
model; the published AlexNet OursA is exported in test_published_models.py."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest

from caevpr.cli import commands
from caevpr.release import modelcard
from caevpr.release import describer as D
from caevpr.release.onnx import INPUT, OUTPUT, prepare, session
from conftest import smooth_rgb, tiny_model


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return tiny_model(tmp_path_factory.mktemp("models"))


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(1)
    for i in range(6):
        cv2.imwrite(str(root / f"img{i}.png"), smooth_rgb(rng, 300, 220)[:, :, ::-1])  # resized to 256x192 by both paths
    return sorted(root.glob("*.png"))


@pytest.fixture(scope="module")
def graph(model, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("onnx") / "descriptor.onnx"
    assert commands.main(["export", "--model", str(model), "--onnx", str(path)]) == 0
    return path


def test_onnx_runtimes_descriptors_are_the_pytorch_ones_at_any_batch_size(model, images, graph, tmp_path):
    card = modelcard.read(model)
    torch_path = D.Describer(model).describe(images, tmp_path / ".partial")
    x = prepare(images, card)
    assert x.shape == (len(images), 3, card.height, card.width) and x.dtype == np.float32
    ort = session(graph)
    whole = ort.run([OUTPUT], {INPUT: x})[0]
    one_by_one = np.concatenate([ort.run([OUTPUT], {INPUT: x[i:i + 1]})[0] for i in range(len(x))])  # the batch axis is dynamic
    assert whole.shape == torch_path.shape == (len(images), card.dim)
    cosine = (whole * torch_path).sum(1)
    print(f"per-image cosine, ONNX Runtime against caevpr describe: {np.round(cosine, 7)}")
    assert cosine.min() >= 0.9999
    assert np.allclose(whole, one_by_one, atol=1e-5)
    assert np.allclose(np.linalg.norm(whole, axis=1), 1, atol=1e-5)
    assert ((whole @ whole.T).argsort(1)[:, -2] == (torch_path @ torch_path.T).argsort(1)[:, -2]).all()  # same nearest other image


def test_the_graph_says_what_it_takes_and_gives(model, graph):
    meta = {p.key: p.value for p in onnx.load(str(graph)).metadata_props}
    assert meta["caevpr_model"] == model.name
    assert meta["input"] == "RGB float32 (N, 3, 256, 192) in 0..255"
    inputs = session(graph).get_inputs()
    assert [i.name for i in inputs] == [INPUT] and isinstance(inputs[0].shape[0], str)  # a named, dynamic batch axis


def test_export_refuses_a_bad_name_or_an_incomplete_model_and_leaves_no_file(model, tmp_path, capsys):
    assert commands.main(["export", "--model", str(model), "--onnx", str(tmp_path / "d.pt")]) == 2
    assert "d.pt: the file name must end in .onnx" in capsys.readouterr().err
    empty = tmp_path / "efficientnet_lite0_4-4-4_c1_s44"
    empty.mkdir()
    assert commands.main(["export", "--model", str(empty), "--onnx", str(tmp_path / "d.onnx")]) == 2
    assert "no model card" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.onnx")) and not list(tmp_path.glob(".*tmp*"))
