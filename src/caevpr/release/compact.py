"""A published model folder: the card, float16 last-epoch weights and test metrics, and the backbone and CAE
rebuilt from it."""
from __future__ import annotations

from pathlib import Path

import torch

from ..models.backbones import Backbone, WeightsError, load_backbone
from ..models.cae import CAE
from ..run.atomic import atomic_write
from ..store.checkpoints import ENCODER_ONLY, LAST, load_model
from .modelcard import ModelCard, ModelError

COMPACT = "last.fp16.pt"  # a published model folder's weights (caevpr publish), beside its model.json


TEST_METRICS = "test.json"  # a published model folder's test metrics per pair, from its run's evaluation


def model_backbone(card: ModelCard, model_dir: str | Path, weights: str | None = None) -> Backbone:
    """The frozen backbone a model was trained on, with its own weights (or `weights`, which must be the
    same: the card's weights identity is checked), so that its maps are the ones the CAE learned."""
    try:
        backbone = load_backbone(card.backbone, weights or card.weights, card.preprocess)
    except (WeightsError, FileNotFoundError, OSError) as err:
        raise ModelError(f"{model_dir}: its backbone {card.backbone} needs the weights {weights or card.weights!r} "
                         f"({card.weights_identity}), which cannot be loaded here: {err}; pass --weights FILE") from err
    if backbone.weights != card.weights_identity:
        raise ModelError(f"{model_dir}: trained on {card.backbone} maps made with weights {card.weights_identity}, but "
                         f"{weights or card.weights!r} gives {backbone.weights}; pass --weights with the model's own weights")
    return backbone


def save_compact(last: str | Path, path: str | Path) -> None:
    """Write a checkpoint's encoder weights rounded to float16, with its configuration and epoch: what a published
    model folder keeps. The descriptor needs only the encoder (the decoder served the training), so this is about
    a quarter of `last.pt` and a twelfth of the training checkpoint with its optimiser state."""
    ckpt = torch.load(last, map_location="cpu", weights_only=True)
    compact = {"config": ckpt["config"], "epoch": ckpt["epoch"], "parts": ENCODER_ONLY,
               "model": {k: v.half() if v.is_floating_point() else v for k, v in ckpt["model"].items()
                         if not k.startswith("decoder.")}}
    with atomic_write(path) as tmp:
        torch.save(compact, tmp)


def model_cae(card: ModelCard, model_dir: str | Path) -> CAE:
    """The model folder's trained CAE (its evaluated, last-epoch weights: `last.pt`, or `last.fp16.pt` in a
    published folder, computed in float32 either way), in eval mode."""
    for name in (LAST, COMPACT):
        if (Path(model_dir) / name).is_file():
            return load_model(Path(model_dir) / name, card.in_shape).float()
    raise ModelError(f"{Path(model_dir) / LAST}: no trained weights; this model folder is incomplete (dvc repro)")
