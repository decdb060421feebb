"""The model card written beside every trained CAE: what it is, what it was trained on, how well it did.

`data/models/<config>/model.json` says everything `caevpr describe` needs to rebuild the descriptor exactly as
the pipeline computes it (backbone and its weights' identity, input size and preprocessing, precision, CAE
shape), and what a reader of the model wants to know (training data, epochs, validation metrics, commit).
Test metrics are added by `caevpr info` from the evaluation's saved results, where they exist.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from ..run.atomic import atomic_write

CARD = "model.json"
FORMAT = 1


class ModelError(RuntimeError):
    """A model folder that cannot be used: missing, incomplete, or of an unknown format."""


@dataclass(frozen=True)
class ModelCard:
    """One trained CAE: backbone and input, CAE shape, training, and validation results."""

    config: str  # efficientnet_lite0_128-128-128_c1_s43
    backbone: str
    weights: str  # as given in features.backbones (imagenet, random, or a file path)
    weights_identity: str  # what those weights were when the maps were made (a hash for files)
    preprocess: str  # the input normalisation: torchvision, inception or matconvnet
    height: int
    width: int
    precision: str  # of the backbone maps: fp32 or bf16-autocast
    image_format: str  # of the training images: rgb or a Bayer pattern
    in_shape: tuple[int, int, int]  # backbone map (C, H, W)
    d1: int
    d2: int
    d3: int
    variant: str
    seed: int
    dim: int  # descriptor size
    epochs: int
    training: dict  # dataset, region, number of maps, batch size, lr, precision
    validation: dict  # the train stage's validation Recall@1/5 (and the untrained encoder's, the raw map's)
    commit: str
    format: int = FORMAT
    compiled: bool = False  # the maps were made by the compiled backbone (features.compile); older cards: eager

    @property
    def method(self) -> str:
        """The name the evaluation gives this CAE (`cae <backbone> <d1-d2-d3>_<variant>_s<seed>`)."""
        return f"cae {self.backbone} {self.config[len(self.backbone) + 1:]}"

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)


def write(folder: str | Path, card: ModelCard) -> Path:
    """Write `<folder>/model.json` atomically; returns its path."""
    path = Path(folder) / CARD
    with atomic_write(path) as tmp:
        Path(tmp).write_text(card.to_json())
    return path


def read(folder: str | Path) -> ModelCard:
    """The card of a model folder; a missing folder, checkpoint or card stops with what to do."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ModelError(f"{folder}: no such model folder; give a trained model, e.g. data/models/<config> (dvc repro trains them)")
    path = folder / CARD
    if not path.is_file():
        raise ModelError(f"{path}: no model card; this folder is not a complete trained model (rerun its train stage: dvc repro)")
    raw = json.loads(path.read_text())
    if raw.get("format") != FORMAT:
        raise ModelError(f"{path}: model card format {raw.get('format')!r}, this caevpr reads format {FORMAT}")
    raw["in_shape"] = tuple(raw["in_shape"])
    return ModelCard(**raw)


def of_training(cfg, P, store_index: dict, summary: dict, commit: str) -> ModelCard:
    """The card of a configuration the train stage just trained: `store_index` is the index of one of its
    training feature stores (the backbone's identity as the maps were made), `summary` the training summary."""
    bp = next(b for b in P.features.backbones if b.name == cfg.backbone)
    tp = P.train.recipe_for(getattr(cfg, "recipe", ""))
    return ModelCard(
        config=cfg.name, backbone=cfg.backbone, weights=bp.weights, weights_identity=store_index["weights"],
        preprocess=store_index["preprocess"], height=store_index["height"], width=store_index["width"],
        precision=store_index["precision"], image_format=store_index["image_format"],
        in_shape=tuple(store_index["shape"][1:]), d1=cfg.d1, d2=cfg.d2, d3=cfg.d3, variant=cfg.variant, seed=cfg.seed,
        dim=summary["dim"], epochs=summary["epochs"],
        training={"dataset": P.data.describe(), "region": "train", "maps": summary["train_images"],
                  "batch_size": tp.batch_size, "lr": tp.lr, "precision": summary["precision"],
                  **({"recipe": cfg.recipe, "colour_jitter": P.train.jitters(cfg.recipe)} if cfg.recipe else {})},
        validation={k: summary[k] for k in ("val_r1", "val_r5", "untrained_val_r1", "raw_val_r1", "raw_val_r5",
                                            "best_epoch", "best_val_r1")},
        commit=commit, compiled=store_index.get("compiled", False),
    )


def test_metrics(card: ModelCard, eval_dir: str | Path = "reports/eval") -> dict:
    """This model's test metrics per evaluated pair, with their 95% intervals, from the evaluation's saved
    results (`reports/eval/<pair>/metrics.json`); empty where none were saved."""
    out = {}
    for f in sorted(Path(eval_dir).glob("*/metrics.json")):
        saved = json.loads(f.read_text())
        m = saved["methods"].get(card.method)
        if m:
            out[saved.get("label", f.parent.name)] = {k: round(v, 4) for k, v in m.items()
                                                      if k.startswith(("AP", "R@")) and isinstance(v, float)}
    return out
