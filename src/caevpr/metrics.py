"""Retrieval metrics of place recognition, from nearest neighbours and per-query ground truth."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .retrieval import Neighbours


def correct_matrix(nn: Neighbours, positives: Sequence[np.ndarray]) -> np.ndarray:
    """(M, k) booleans: is the j-th retrieved database image of query i a correct match?"""
    if len(positives) != len(nn.index):
        raise ValueError(f"{len(positives)} positive lists for {len(nn.index)} queries")
    return np.stack([np.isin(row, pos) for row, pos in zip(nn.index, positives)]) if len(positives) else np.zeros((0, nn.index.shape[1]), bool)


def recall_at_n(nn: Neighbours, positives: Sequence[np.ndarray], ns: Sequence[int] = (1, 5, 10, 20)) -> dict[int, float]:
    """Recall@N: the share of queries with a correct match among their N nearest database images."""
    hit = correct_matrix(nn, positives)
    k = hit.shape[1]
    out = {}
    for n in ns:
        if n > k:
            raise ValueError(f"Recall@{n} needs at least {n} neighbours per query, got {k}")
        out[n] = float(hit[:, :n].any(axis=1).mean()) if len(hit) else float("nan")
    return out
