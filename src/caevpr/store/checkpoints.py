"""A trained CAE's folder: the checkpoint files the train stage writes (whole or not at all) and reads back."""
from __future__ import annotations

import re
from pathlib import Path

import torch

from ..models.cae import CAE, CAEConfig
from ..run.atomic import atomic_write

STATE, LAST, BEST = "state.pt", "last.pt", "best.pt"  # resumable state, last epoch, best validation epoch


def _tensor_bytes(obj) -> int:
    """Bytes of the tensors in a (nested) checkpoint: about what torch.save writes."""
    if isinstance(obj, torch.Tensor):
        return obj.numel() * obj.element_size()
    if isinstance(obj, dict):
        return sum(_tensor_bytes(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_tensor_bytes(v) for v in obj)
    return 0


def save_checkpoint(obj, path: Path) -> None:
    """A checkpoint written whole or not at all (a full disk: DiskFull, the previous checkpoint kept)."""
    with atomic_write(path, needed=_tensor_bytes(obj)) as tmp:
        torch.save(obj, tmp)


RESUMING = "resuming {name} after epoch {epoch} of {epochs}"  # what a resumed training prints, for its log's readers


def resumed_after(log: str) -> int | None:
    """The epoch a training's printed log (a rendered stage notebook) says it resumed after; None if it did not."""
    pattern = re.escape(RESUMING).replace(r"\{name\}", r"\S+").replace(r"\{epoch\}", r"(\d+)").replace(r"\{epochs\}", r"\d+")
    found = re.search(pattern, log)
    return int(found.group(1)) if found else None


ENCODER_ONLY = "encoder"  # a checkpoint's `parts` when it holds only the encoder (a published last.fp16.pt)


def load_model(path: str | Path, in_shape: tuple[int, int, int]) -> CAE:
    """A trained CAE from `last.pt` / `best.pt`, in eval mode; from an encoder-only checkpoint (a published model
    folder's), one without a decoder: it describes places but cannot reconstruct maps."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    c = ckpt["config"]
    model = CAE(CAEConfig(tuple(in_shape), c["d1"], c["d2"], c["d3"], c["variant"]))
    if ckpt.get("parts") == ENCODER_ONLY:
        model.decoder = None  # so that the strict load below checks every encoder weight is there
    model.load_state_dict(ckpt["model"])
    return model.eval()


WHITENING = "whitening.npz"  # in a c1 CAE's model folder: the PCA of its codes of the training maps
