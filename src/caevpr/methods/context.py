"""What computing descriptors needs: the `Context` of opened stores, fitted PCAs and trained CAEs, the `Sources`
they are loaded from, and where the baselines stage keeps a fitted PCA."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..models.pca import PCAModel
from ..store.features import FeatureStore


@dataclass
class Context:
    """What describing images needs: per backbone its stores, fitted PCAs and trained CAEs."""

    stores: dict[str, dict[str, FeatureStore]]  # backbone -> store name -> store
    pcas: dict[tuple, PCAModel] = field(default_factory=dict)  # (backbone, dim); ("cae", config) for whitened codes
    caes: dict[str, torch.nn.Module] = field(default_factory=dict)  # config name -> model
    netvlad: torch.nn.Module | None = None
    gem_p: float = 3.0
    chunk: int = 1024
    # one PCA's codes of the traversals described last, (backbone, dim, traversal, images) -> (N, dim): PCA, its
    # whitening and the regularised one scale the same projection, the costly part for a long map
    pca_codes: dict[tuple, np.ndarray] = field(default_factory=dict)
    # a whitened CAE's codes, (config, traversal, images) -> its chunks' (n, dim) codes: the CAE's method and its
    # whitenings (`cae_whiten`) describe the same traversals with the same encoder; the oldest are dropped beyond
    # cae_whiten.CAE_CODES_BYTES
    cae_codes: dict[tuple, list[np.ndarray]] = field(default_factory=dict)
    # the Gram root of the pair projected last, (backbone, database, images, query, images) -> (N, N): every
    # random projection of one pair's maps samples from it (projection.RandomProjections.pair_descriptors)
    gram_roots: dict[tuple, torch.Tensor] = field(default_factory=dict)
    # method name -> what its fitted or trained part was made from (a PCA's training maps and dimension, a CAE's
    # weights, a whitening's CAE and maps; {} for a method with none): part of its saved scores' identity
    # (stages.evaluate.score_identity). A method without an entry (NetVLAD) is always scored afresh.
    made_from: dict[str, dict] = field(default_factory=dict)

    def weights(self) -> dict[str, str]:
        """backbone -> the identity of the weights its maps were made with (a SHA-256 for files and folders)."""
        return {b: next(iter(stores.values())).index["weights"] for b, stores in self.stores.items()}

    def map_shape(self, backbone: str) -> tuple[int, int, int]:
        """(C, H, W) of the backbone's stored maps."""
        return tuple(next(iter(self.stores[backbone].values())).shape[1:])


@dataclass
class Sources:
    """Where a method's fitted and trained parts are loaded from: the baselines stage's PCAs, the train stage's
    model folders, and the split (the training region a whitening is fitted on, and whose maps a fit records)."""

    params: object
    baselines_dir: Path
    models_dir: Path
    split: object = None
    available: list = field(default_factory=list)  # every method being loaded (a whitening is fitted to its largest)
    _training_maps: dict[str, str] = field(default_factory=dict)

    def training_maps(self, ctx: Context, backbone: str) -> str | None:
        """The fingerprint of the training-region maps the backbone's fits were made from (None without a split)."""
        from ..store.mapsets import region_set

        if self.split is not None and backbone not in self._training_maps:
            self._training_maps[backbone] = region_set(self.split, ctx.stores[backbone], "train").fingerprint()
        return self._training_maps.get(backbone)


def pca_path(folder: str | Path, backbone: str, name: str) -> Path:
    """Where the baselines stage keeps a fitted PCA: `<folder>/<backbone>/<name>.npz` (name: pca-<dim>)."""
    return Path(folder) / backbone / f"{name}.npz"
