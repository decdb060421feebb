"""The raw map flattened and L2-normalised (the paper's AlexNet/VGG16 rows), and global pooling of the map over
H x W: `gem`, `max`, `avg` (C-d)."""
from __future__ import annotations

import numpy as np
import torch

from ..retrieval.search import l2_normalise

POOLINGS = ("gem", "max", "avg")


def pool(maps: np.ndarray, how: str, p: float = 3.0) -> np.ndarray:
    """(N, C, H, W) maps -> (N, C) pooled descriptors, L2-normalised. GeM clamps at 1e-6 first (Radenovic
    et al.): the maps are taken before the ReLU, so their negative values carry no GeM response."""
    x = torch.from_numpy(np.asarray(maps, dtype=np.float32))
    if how == "max":
        d = x.amax(dim=(2, 3))
    elif how == "avg":
        d = x.mean(dim=(2, 3))
    elif how == "gem":
        d = x.clamp(min=1e-6).pow(p).mean(dim=(2, 3)).pow(1.0 / p)
    else:
        raise ValueError(f"pooling must be one of {POOLINGS}, got {how!r}")
    return torch.nn.functional.normalize(d, dim=1).numpy()


def flat_normalised(maps: np.ndarray) -> np.ndarray:
    return l2_normalise(np.asarray(maps).reshape(len(maps), -1))
