"""Nearest-neighbour search between query and database descriptors, in chunks so memory stays bounded.

Descriptors are L2-normalised, so the nearest neighbours by Euclidean distance are those of largest cosine
similarity (|a - b|^2 = 2 - 2 a.b). A `Descriptors` source hands out rows a chunk at a time, so a
614,400-d raw map never has to sit in memory for the whole database.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch


def l2_normalise(rows: np.ndarray, in_place: bool = False) -> np.ndarray:
    """Each row of a 2-D array scaled to unit length, as float32 (all-zero rows stay zero); `in_place`
    reuses a float32 input's memory instead of copying it."""
    v = rows if in_place and rows.dtype == np.float32 else np.array(rows, dtype=np.float32)
    step = max(1, READ_BYTES // (4 * max(v.shape[1], 1)))  # norm's squares of a few rows at a time, not a copy of all
    for a in range(0, len(v), step):
        v[a:a + step] /= np.maximum(np.linalg.norm(v[a:a + step], axis=1, keepdims=True), 1e-12)
    return v


# float32 bytes one block of descriptors may take: chunks of long descriptors (the raw 614,400-d VGG16 map)
# get fewer rows (327 for it), so a query block, a database block and their read buffers stay within ~2.5 GB;
# 1024 rows of the 134,400-d EfficientNet-Lite0 map still fit
BLOCK_BYTES = 768 << 20
READ_BYTES = 64 << 20  # float16 maps read from a store at a time while filling a block


def block_rows(dim: int, chunk: int) -> int:
    """Rows per block for `dim`-d descriptors: `chunk`, or fewer where that would pass BLOCK_BYTES."""
    return max(1, min(chunk, BLOCK_BYTES // (4 * max(dim, 1))))


class Descriptors(Protocol):
    """Rows of L2-normalised descriptors, read a chunk at a time."""

    @property
    def dim(self) -> int: ...

    def __len__(self) -> int: ...

    def chunk(self, start: int, stop: int) -> np.ndarray: ...


@dataclass(frozen=True)
class InMemory:
    """Descriptors already in memory: an (N, D) array, normalised here."""

    values: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "values", l2_normalise(self.values))

    def __len__(self) -> int:
        return len(self.values)

    @property
    def dim(self) -> int:
        return self.values.shape[1]

    def chunk(self, start: int, stop: int) -> np.ndarray:
        return self.values[start:stop]


@dataclass(frozen=True, eq=False)
class RawMaps:
    """The raw baseline: backbone maps of some store rows, flattened (C, H, W order) and L2-normalised,
    read from the store a chunk at a time."""

    store: "FeatureStore"  # noqa: F821 (caevpr.store.features.FeatureStore)
    rows: np.ndarray

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def dim(self) -> int:
        return int(np.prod(self.store.shape[1:]))

    def chunk(self, start: int, stop: int) -> np.ndarray:
        rows = self.rows[start:stop]
        out = np.empty((len(rows), self.dim), dtype=np.float32)
        step = max(1, READ_BYTES // (2 * self.dim))  # float16 reads of at most READ_BYTES beside the block
        for a in range(0, len(rows), step):
            out[a:a + step] = self.store.read(rows[a:a + step]).reshape(-1, self.dim)
        return l2_normalise(out, in_place=True)


@dataclass(frozen=True)
class Neighbours:
    """For each query, the `k` nearest database rows (best first) and their cosine similarities."""

    index: np.ndarray  # (M, k) int64
    similarity: np.ndarray  # (M, k) float32

    @property
    def distance(self) -> np.ndarray:
        """Euclidean distances between the L2-normalised descriptors."""
        return np.sqrt(np.clip(2.0 - 2.0 * self.similarity, 0.0, None))


def top_k(queries: Descriptors, database: Descriptors, k: int, chunk: int = 1024) -> Neighbours:
    """The k most similar database rows for every query, by chunked matrix products (never a full M x N
    float64 matrix): memory is bounded by `chunk` x `chunk` similarities plus one block of each side
    (`block_rows`: fewer than `chunk` rows for very long descriptors)."""
    chunk = block_rows(queries.dim, chunk)
    n = len(database)
    k = min(k, n)
    all_idx, all_sim = [], []
    for qa in range(0, len(queries), chunk):
        q = torch.from_numpy(np.ascontiguousarray(queries.chunk(qa, min(qa + chunk, len(queries))), dtype=np.float32))
        best_sim = torch.full((len(q), k), -torch.inf)
        best_idx = torch.zeros((len(q), k), dtype=torch.int64)
        for da in range(0, n, chunk):
            d = torch.from_numpy(np.ascontiguousarray(database.chunk(da, min(da + chunk, n)), dtype=np.float32))
            sim = q @ d.T
            block_sim, block_idx = torch.topk(sim, min(k, len(d)), dim=1)  # this block's best k, then merge
            by_index = torch.sort(block_idx, dim=1).indices  # candidates in database order, so that
            block_sim, block_idx = block_sim.gather(1, by_index), block_idx.gather(1, by_index) + da
            cand_sim = torch.cat([best_sim, block_sim], dim=1)
            cand_idx = torch.cat([best_idx, block_idx], dim=1)
            # ... a stable sort on -similarity keeps the lower database index first among equal similarities
            order = torch.sort(-cand_sim, dim=1, stable=True).indices[:, :k]
            best_sim, best_idx = cand_sim.gather(1, order), cand_idx.gather(1, order)
            del d, sim  # release this block before the next is read, so only one is ever held
        del q
        all_idx.append(best_idx.numpy())
        all_sim.append(best_sim.numpy())
    return Neighbours(index=np.concatenate(all_idx), similarity=np.concatenate(all_sim))


@dataclass(frozen=True)
class DistanceHistograms:
    """L2 distances between the (normalised) descriptors of all query-database pairs, true and false matches."""

    edges: np.ndarray
    true_counts: np.ndarray
    false_counts: np.ndarray
    true_mean: float
    false_mean: float

    @property
    def gap(self) -> float:
        """Mean false-match distance minus mean true-match distance (the paper: NetVLAD 0.185, OursV 0.323)."""
        return self.false_mean - self.true_mean


def distance_histograms(queries: Descriptors, database: Descriptors, positives, bins: int = 100, chunk: int = 1024):
    """Histograms over [0, 2] of the L2 distances of all query-database pairs, split into true and false
    matches by `positives` (per query, the correct database rows); chunked like `top_k`."""
    chunk = block_rows(queries.dim, chunk)
    edges = np.linspace(0.0, 2.0, bins + 1)
    true_counts, false_counts = np.zeros(bins, np.int64), np.zeros(bins, np.int64)
    sums, counts = np.zeros(2), np.zeros(2, np.int64)
    n = len(database)
    for qa in range(0, len(queries), chunk):
        q = torch.from_numpy(np.ascontiguousarray(queries.chunk(qa, min(qa + chunk, len(queries))), dtype=np.float32))
        truth = np.zeros((len(q), n), dtype=bool)
        for i, pos in enumerate(positives[qa:qa + len(q)]):
            truth[i, pos] = True
        for da in range(0, n, chunk):
            d = torch.from_numpy(np.ascontiguousarray(database.chunk(da, min(da + chunk, n)), dtype=np.float32))
            dist = torch.sqrt(torch.clamp(2.0 - 2.0 * (q @ d.T), min=0.0)).numpy()
            t = truth[:, da:da + len(d)]
            for k, (mask, hist) in enumerate(((t, true_counts), (~t, false_counts))):
                values = dist[mask]
                hist += np.histogram(values, bins=edges)[0]
                sums[k] += values.sum(dtype=np.float64)
                counts[k] += values.size
            del d, dist, t, mask, values  # release this block before the next is read
        del q, truth
    means = np.divide(sums, counts, out=np.full(2, np.nan), where=counts > 0)
    return DistanceHistograms(edges, true_counts, false_counts, float(means[0]), float(means[1]))
