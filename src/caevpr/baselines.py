"""The descriptors the CAE is compared with, computed from the same cached backbone maps.

`raw`: the whole map flattened and L2-normalised (the paper's AlexNet/VGG16 rows); `gem`, `max`, `avg`:
global pooling of the map over H x W (C-d); `pca` / `pca_whiten`: the raw map projected onto principal
components fitted on training-region maps only (scikit-learn's IncrementalPCA, a batch at a time, so
memory stays bounded); `netvlad`: available only with a Pitts30k NetVLAD checkpoint.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from sklearn.decomposition import IncrementalPCA

from .io import atomic_write
from .methods import NETVLAD_DIM, listed, pca_dimensions, pca_path
from .retrieval import l2_normalise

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


def _flat_normalised(maps: np.ndarray) -> np.ndarray:
    return l2_normalise(np.asarray(maps).reshape(len(maps), -1))


@dataclass(frozen=True)
class PCAModel:
    """Principal components of L2-normalised raw maps (fitted on training maps), applied with or without
    whitening; projections are L2-normalised again."""

    mean: np.ndarray  # (D,)
    components: np.ndarray  # (k, D)
    explained_variance: np.ndarray  # (k,)

    @property
    def dim(self) -> int:
        return len(self.components)

    def project(self, maps: np.ndarray, whiten: bool) -> np.ndarray:
        z = (_flat_normalised(maps) - self.mean) @ self.components.T
        if whiten:
            z = z / np.sqrt(self.explained_variance + 1e-9)
        return l2_normalise(z)

    def save(self, path: str | Path) -> None:
        with atomic_write(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, mean=self.mean, components=self.components, explained_variance=self.explained_variance)

    @classmethod
    def load(cls, path: str | Path) -> "PCAModel":
        with np.load(path) as z:
            return cls(z["mean"], z["components"], z["explained_variance"])


@dataclass(frozen=True)
class RandomProjection:
    """A Gaussian random projection of the L2-normalised raw map to `dim` (then L2-normalised again): the
    baseline any compression should beat at equal size. The D x dim matrix is drawn block by block of input
    rows from (`seed`, block), so the same seed always gives the same projection. Held whole (and kept for
    the next call: a pair's database and queries use the same one) when it takes at most `HOLD_BYTES`;
    larger ones (VGG16's 614,400 x 4096 is 10 GB in float32) are drawn again a block at a time at every use,
    so they cost BLOCK x dim floats."""

    dim: int
    seed: int = 0

    BLOCK = 4096
    HOLD_BYTES = 3 * 2**30

    def matrix_block(self, start: int, rows: int) -> torch.Tensor:
        g = torch.Generator().manual_seed(int(np.random.SeedSequence([self.seed, start // self.BLOCK]).generate_state(1)[0]))
        return torch.randn((rows, self.dim), generator=g)  # torch draws normals ~2x faster than numpy

    def project(self, maps: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(_flat_normalised(maps).astype(np.float32))
        d = x.shape[1]
        if d * self.dim * 4 <= self.HOLD_BYTES:
            z = x @ _held_matrix(self, d)
        else:
            z = torch.zeros((len(x), self.dim))
            for a in range(0, d, self.BLOCK):
                b = min(a + self.BLOCK, d)
                z += x[:, a:b] @ self.matrix_block(a, b - a)
        return l2_normalise(z.numpy())


@lru_cache(maxsize=2)  # the evaluation's two projections (one per CAE size) of one backbone
def _held_matrix(rp: RandomProjection, d: int) -> torch.Tensor:
    return torch.cat([rp.matrix_block(a, min(a + rp.BLOCK, d) - a) for a in range(0, d, rp.BLOCK)])


def fit_pca(maps, dim: int, batch: int = 512, transform=None) -> PCAModel:
    """IncrementalPCA of `maps` (a MapSet of training maps) to `dim` components, reading `batch` maps at a time,
    each batch first turned into descriptors by `transform` if given (e.g. NetVLAD). `dim` is capped at the
    number of training maps (a PCA has no more components than samples)."""
    transform = transform or (lambda m: m)
    n = len(maps)
    k = min(dim, n)
    batch = max(batch, k)
    ipca = IncrementalPCA(n_components=k)
    starts = list(range(0, n, batch))
    if len(starts) > 1 and n - starts[-1] < k:  # every partial fit needs at least k samples
        starts.pop()
    for i, a in enumerate(starts):
        b = n if i == len(starts) - 1 else a + batch
        ipca.partial_fit(_flat_normalised(transform(maps.read(np.arange(a, b)).numpy())))
    return PCAModel(ipca.mean_.astype(np.float32), ipca.components_.astype(np.float32),
                    ipca.explained_variance_.astype(np.float32))


def fit_all(P, split, features_dir: str | Path, out: str | Path) -> "pd.DataFrame":
    """The baselines stage: a PCA per cached backbone and per `evaluate.pca_dims`, fitted on the training
    region's maps (never validation or test), saved as `<out>/<backbone>/pca-<dim>.npz`."""
    import pandas as pd

    from .features import open_stores
    from .train import region_set

    rows = []
    with_netvlad = any(m.kind == "netvlad" for m in listed(P)[0])
    for bp in P.features.backbones:
        stores = open_stores(features_dir, bp, P.features, list(split.used()))
        maps = region_set(split, stores, "train")
        fits = [(dim, f"pca-{dim}", None) for dim in pca_dimensions(P, bp.name)]
        if with_netvlad and bp.name == "vgg16":
            from .netvlad import load_netvlad

            layer = load_netvlad(P.evaluate.netvlad)
            fits.append((NETVLAD_DIM, f"netvlad-pca-{NETVLAD_DIM}", lambda m: layer(torch.from_numpy(m).float()).numpy()))
        fitted = {}  # dimensions asked for above the number of training maps are all capped to it: fit it once
        for dim, name, transform in fits:
            key = (min(dim, len(maps)), transform is None)
            pca = fitted[key] if key in fitted else fit_pca(maps, dim, transform=transform)
            fitted[key] = pca
            pca.save(pca_path(out, bp.name, name))
            rows.append({"backbone": bp.name, "fit": name, "asked": dim, "components": pca.dim, "training maps": len(maps),
                         "input dimension": pca.components.shape[1],
                         "variance of the first component": float(pca.explained_variance[0])})
    return pd.DataFrame(rows)
