"""The N x N Gram matrix of N flattened maps, streamed a block of columns at a time, so that memory is bounded
by N and not by the maps' dimension: the exact PCA and the random projection's exact sampling
(`RandomProjection.project_together`) both need it."""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ..run.progress import progress

Columns = Callable[[int, int], np.ndarray]  # (a, b) -> the (N, b - a) float32 columns a..b of the flattened maps


def map_columns(maps, a: int, b: int) -> np.ndarray:
    """float32 columns a..b of every flattened map of a MapSet, (N, b - a), in sample order."""
    out = np.empty((len(maps), b - a), dtype=np.float32)
    for s, store in enumerate(maps.stores):
        sel = np.flatnonzero(maps.which == s)
        out[sel] = store.read_columns(maps.rows[sel], a, b)
    return out


def column_blocks(n: int, d: int, block_bytes: int) -> list[tuple[int, int]]:
    """Column ranges of at most `block_bytes` of float32 for n rows."""
    width = int(max(1, min(d, block_bytes // (4 * n))))
    return [(a, min(a + width, d)) for a in range(0, d, width)]


def gram_matrix(columns: Columns, n: int, blocks, dtype, desc: str = "PCA Gram matrix") -> torch.Tensor:
    """X X^T of the (N, D) matrix read a block of columns at a time (each block's product in float32)."""
    gram = torch.zeros((n, n), dtype=dtype)
    for a, b in progress(blocks, desc=desc, leave=False, disable=len(blocks) == 1):
        x = torch.from_numpy(np.ascontiguousarray(columns(a, b), dtype=np.float32))
        gram += (x @ x.T).to(dtype)
    return gram


def normalise_gram(gram: torch.Tensor) -> torch.Tensor:
    """In place: the Gram matrix of the rows L2-normalised. Returns the rows' norms."""
    norms = gram.diagonal().sqrt().clamp(min=1e-12)
    gram /= norms[:, None]
    gram /= norms[None, :]
    return norms


def centre_gram(gram: torch.Tensor) -> None:
    """In place: the Gram matrix of the rows centred, (I - 11^T/N) G (I - 11^T/N)."""
    centre = gram.mean(dim=1)
    gram -= centre[:, None]
    gram -= centre[None, :]
    gram += centre.mean()
