"""Maps read from the stores as one sample set: a region's maps across traversals (`MapSet`) and, for the
authors' recipe, one colour-jittered copy of each training map drawn per epoch (`JitterDraw`)."""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np
import torch

from .features import JITTER, FeatureStore


@dataclass(frozen=True, eq=False)
class MapSet:
    """Maps drawn from several stores: sample i is row `rows[i]` of store `which[i]`."""

    stores: tuple[FeatureStore, ...]
    which: np.ndarray
    rows: np.ndarray

    @classmethod
    def of(cls, parts: list[tuple[FeatureStore, np.ndarray]]) -> "MapSet":
        parts = [(s, np.asarray(r, dtype=np.int64)) for s, r in parts if len(r)]
        if not parts:
            raise ValueError("no maps: the split left no images in this region")
        which = np.concatenate([np.full(len(r), i) for i, (_, r) in enumerate(parts)])
        return cls(tuple(s for s, _ in parts), which, np.concatenate([r for _, r in parts]))

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.stores[0].shape[1:]

    def read(self, idx: np.ndarray) -> torch.Tensor:
        """float32 maps of samples `idx`, in that order."""
        out = np.empty((len(idx), *self.shape), dtype=np.float16)
        for s in np.unique(self.which[idx]):
            sel = np.flatnonzero(self.which[idx] == s)
            out[sel] = self.stores[s].read(self.rows[idx[sel]])
        return torch.from_numpy(out).float()

    def for_epoch(self, seed: int, epoch: int) -> "MapSet":
        """The samples of one epoch: all of them, every epoch (JitterDraw draws instead)."""
        return self

    def fingerprint(self) -> str:
        """Identity of the samples (store weights, images and rows), for checking a checkpoint is resumable."""
        h = hashlib.sha256()
        for s in self.stores:
            h.update(json.dumps([s.index["weights"], s.index["precision"], s.index.get("compiled", False),
                                 s.index["images"]]).encode())
        h.update(self.which.tobytes() + self.rows.tobytes())
        return h.hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class JitterDraw:
    """The authors' colour-jitter augmentation at the cost of a plain epoch: `copies[k]` holds the (k+1)-th cached
    colour-jittered copy (extract.color_jitter) of every training map, in one order of places, and each epoch takes
    every place once, in a copy drawn from (seed, epoch): the same draw for the same seed, another each epoch."""

    copies: tuple[MapSet, ...]

    def __post_init__(self):
        if len({len(c) for c in self.copies}) != 1:
            raise ValueError(f"the jittered copies hold {[len(c) for c in self.copies]} maps; each must hold every training map")

    def __len__(self) -> int:
        return len(self.copies[0])

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.copies[0].shape

    def drawn(self, seed: int, epoch: int) -> np.ndarray:
        """Which copy of each place epoch `epoch` trains on."""
        return np.random.default_rng([seed, epoch, len(self.copies)]).integers(len(self.copies), size=len(self))

    def for_epoch(self, seed: int, epoch: int) -> MapSet:
        k = self.drawn(seed, epoch)
        offset = np.cumsum([0, *(len(c.stores) for c in self.copies[:-1])])
        which = np.stack([c.which for c in self.copies])[k, np.arange(len(self))] + offset[k]
        rows = np.stack([c.rows for c in self.copies])[k, np.arange(len(self))]
        return MapSet(tuple(s for c in self.copies for s in c.stores), which, rows)

    def fingerprint(self) -> str:
        return hashlib.sha256("".join(c.fingerprint() for c in self.copies).encode()).hexdigest()[:16]


def region_set(split, stores: dict[str, FeatureStore], region: str) -> MapSet:
    """The maps of every traversal's images in `region` (the training set: region "train"), from the stores of the
    images as they are (the colour-jittered copies are `jitter_draw`'s). Traversals with no image in `region` add
    nothing: evaluation-only datasets (`data.test_datasets`) are all test images and never train."""
    parts = []
    for name, store in stores.items():
        if JITTER in name or not (split.regions[name] == region).any():
            continue
        parts.append((store, store.rows(split.in_region(name, region).images)))
    return MapSet.of(parts)


def jitter_draw(split, stores: dict[str, FeatureStore]) -> JitterDraw:
    """The training maps of a recipe with colour jitter: every `<traversal>~jitter<k>` store among `stores`, copy by
    copy, each in region_set's order of places."""
    ks = sorted({int(n.partition(JITTER)[2]) for n in stores if JITTER in n})
    if not ks:
        raise ValueError("a recipe with jitter needs colour-jittered copies: set features.jitter_copies to 1 or more")

    def copy(name: str, k: int):
        store = stores[f"{name}{JITTER}{k}"]
        return store, store.rows(split.in_region(name, "train").images)

    return JitterDraw(tuple(MapSet.of([copy(name, k)
                                       for name in stores if JITTER not in name and (split.regions[name] == "train").any()])
                            for k in ks))
