"""A trained model's whole place descriptor as one ONNX graph, for ONNX Runtime or TensorRT on a robot.

The graph takes RGB images as float32 (N, 3, H, W) in 0..255, at the model card's input size, with a dynamic
batch axis, and does everything the pipeline does after decoding and resizing: the backbone's pixel
normalisation, the frozen backbone to conv5 (before its ReLU), the CAE's layer norm and encoder, flatten in
C, H, W order and L2 normalisation (`CAE.describe`). Decoding and resizing stay outside the graph, as in any
deployment: `prepare` does them as the feature stage does (antialiased bilinear resize, `extract.BackboneInputs`).

The graph computes in fp32 and keeps the maps in fp32, where the pipeline rounds them to float16 in its store
(and may compute them in bf16, see the card's `precision`); `export` checks that ONNX Runtime's descriptors
agree with the PyTorch path on a probe batch before it keeps the file.
"""
from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..models.backbones import Backbone
from ..models.cae import CAE
from ..run.atomic import atomic_write
from .compact import model_backbone, model_cae
from .modelcard import ModelCard, read

INPUT, OUTPUT = "rgb", "descriptor"
MIN_COSINE = 0.9999  # the probe batch's agreement with PyTorch below which the export is refused


class DescriptorNet(nn.Module):
    """RGB 0..255 float32 (N, 3, H, W) -> L2-normalised descriptors (N, D): the backbone and the encoder."""

    def __init__(self, backbone: Backbone, cae: CAE):
        super().__init__()
        self.preprocess = backbone.preprocess
        self.trunk = backbone.trunk.eval()
        self.cae = cae.eval()

    def forward(self, rgb255: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.cae.encode(self.trunk(self.preprocess(rgb255))).flatten(1), dim=1)


@dataclass(frozen=True)
class Exported:
    """An exported graph and how well ONNX Runtime reproduced PyTorch on the probe batch."""

    path: Path
    height: int
    width: int
    dim: int
    min_cosine: float


def descriptor_net(model_dir: str | Path, weights: str | None = None) -> tuple[DescriptorNet, ModelCard]:
    """The whole descriptor of a model folder as one PyTorch module, with the folder's card."""
    card = read(model_dir)
    return DescriptorNet(model_backbone(card, model_dir, weights), model_cae(card, model_dir)).eval(), card


def prepare(images, card: ModelCard) -> np.ndarray:
    """The graph's input for image files: decoded (in the card's image format) and resized as the feature
    stage does, float32 (N, 3, H, W) in 0..255."""
    from ..store.extract import BackboneInputs

    loader = BackboneInputs([str(p) for p in images], card.image_format, card.height, card.width)
    return np.stack([loader[i][1].numpy() for i in range(len(loader))]).astype(np.float32)


def session(path: str | Path):
    """An ONNX Runtime session on the CPU for an exported graph."""
    import onnxruntime as ort

    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def export(model_dir: str | Path, path: str | Path, weights: str | None = None, probe: int = 2, seed: int = 0) -> Exported:
    """Write the model folder's descriptor as an ONNX graph to `path` (atomically), after checking that ONNX
    Runtime gives the PyTorch descriptors (cosine >= MIN_COSINE) on `probe` random images."""
    import onnx

    path = Path(path)
    if path.suffix != ".onnx":  # before the model is loaded: a bad name costs nothing
        raise ValueError(f"--onnx {path}: the file name must end in .onnx")
    net, card = descriptor_net(model_dir, weights)
    path.parent.mkdir(parents=True, exist_ok=True)
    x = torch.rand(probe, 3, card.height, card.width, generator=torch.Generator().manual_seed(seed)) * 255
    with torch.no_grad():
        want = net(x).numpy()
    with atomic_write(path) as tmp:
        with contextlib.redirect_stdout(io.StringIO()):  # the exporter's step-by-step lines; errors still raise
            program = torch.onnx.export(net, (x,), dynamo=True, input_names=[INPUT], output_names=[OUTPUT],
                                        dynamic_shapes=({0: torch.export.Dim("batch")},), external_data=False)
        program.save(str(tmp))
        graph = onnx.load(str(tmp))
        meta = {"caevpr_model": card.config, "input": f"RGB float32 (N, 3, {card.height}, {card.width}) in 0..255",
                "image_format": card.image_format, "descriptor": f"L2-normalised float32 (N, {card.dim})"}
        for key, value in meta.items():
            graph.metadata_props.add(key=key, value=value)
        onnx.save(graph, str(tmp))
        got = session(tmp).run([OUTPUT], {INPUT: x.numpy()})[0]
        cosine = float((got * want).sum(1).min())
        if cosine < MIN_COSINE:
            raise RuntimeError(f"{path}: ONNX Runtime's descriptors differ from PyTorch's (cosine {cosine:.6f} < "
                               f"{MIN_COSINE}); the file was not written")
    return Exported(path, card.height, card.width, card.dim, cosine)
