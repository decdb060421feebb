"""The feature store: each image's backbone map computed once, kept as float16 on disk, read by later stages.

One store per (backbone, weights, resolution, traversal): `maps.npy`, an (N, C, H, W) float16 array that
later stages memory-map or read a batch at a time, and `index.json`, which records what the maps are
(image paths, shape, backbone, weights identity, preprocessing, precision). A store whose index does not
match what is asked for is stale and is never used. A store is built (`extract`) in a `.partial` folder, a fixed batch
at a time, with the finished batches recorded, so a killed run resumes where it stopped and gives the same
bytes; it is renamed into place only when complete.
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..datasets.traversal import Degradation
from ..models.backbones import Backbone

FORMAT_VERSION = 1  # part of every store's identity: bump it when a code change alters the stored maps
MAPS, INDEX, DONE = "maps.npy", "index.json", "done.npy"
DTYPE = np.float16


class StaleStoreError(RuntimeError):
    """A store on disk that does not hold what was asked for (other images, weights, resolution, ...)."""


# ---------------------------------------------------------------- reading

def data_offset(path: Path) -> int:
    """Byte offset of the array data in a .npy file (after its header)."""
    with path.open("rb") as fh:
        version = np.lib.format.read_magic(fh)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        read_header(fh)
        return fh.tell()


def create_npy(path: Path, shape: tuple[int, ...]) -> None:
    """An .npy file of `shape` float16 zeros, sparse on disk until written."""
    with path.open("wb") as fh:
        np.lib.format.write_array_header_2_0(
            fh, {"descr": np.lib.format.dtype_to_descr(np.dtype(DTYPE)), "fortran_order": False, "shape": shape})
        fh.truncate(fh.tell() + int(np.prod(shape)) * np.dtype(DTYPE).itemsize)


@dataclass(frozen=True, eq=False)
class FeatureStore:
    """A complete store: the maps of one traversal's images under one backbone configuration."""

    path: Path
    index: dict

    @property
    def images(self) -> list[str]:
        return self.index["images"]

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return tuple(self.index["shape"])

    def __len__(self) -> int:
        return self.shape[0]

    @property
    def maps(self) -> np.ndarray:
        """All maps as a read-only memory map (touches disk only where indexed)."""
        return np.load(self.path / MAPS, mmap_mode="r")

    def rows(self, images: Sequence[str]) -> np.ndarray:
        """Row of each image path in this store; KeyError names the first image it does not hold."""
        where = {p: i for i, p in enumerate(self.images)}
        missing = [p for p in images if p not in where]
        if missing:
            raise KeyError(f"{self.path}: {len(missing)} image(s) not in the store, e.g. {missing[0]}; rerun the features stage")
        return np.fromiter((where[p] for p in images), dtype=np.int64, count=len(images))

    def read(self, rows: np.ndarray) -> np.ndarray:
        """The maps at `rows` as a float16 array, read with plain file reads (no resident memory map)."""
        rows = np.asarray(rows, dtype=np.int64)
        per_row = int(np.prod(self.shape[1:]))
        nbytes = per_row * np.dtype(DTYPE).itemsize
        out = np.empty((len(rows), *self.shape[1:]), dtype=DTYPE)
        offset = data_offset(self.path / MAPS)
        with (self.path / MAPS).open("rb", buffering=0) as fh:
            order = np.argsort(rows, kind="stable")
            i = 0
            while i < len(order):  # read each run of consecutive rows in one call
                j = i
                while j + 1 < len(order) and rows[order[j + 1]] == rows[order[j]] + 1:
                    j += 1
                start, count = rows[order[i]], j - i + 1
                buf = os.pread(fh.fileno(), nbytes * count, offset + int(start) * nbytes)
                out[order[i:j + 1]] = np.frombuffer(buf, dtype=DTYPE).reshape(count, *self.shape[1:])
                i = j + 1
        return out

    def read_columns(self, rows: np.ndarray, a: int, b: int) -> np.ndarray:
        """Columns a..b of the flattened maps at `rows`, (len(rows), b - a) float16, one plain read per row:
        how a PCA reads a block of columns of maps too large to hold (whole rows go through `read`)."""
        per_row = int(np.prod(self.shape[1:]))
        if a == 0 and b == per_row:
            return self.read(rows).reshape(len(rows), per_row)
        size = np.dtype(DTYPE).itemsize
        out = np.empty((len(rows), b - a), dtype=DTYPE)
        offset = data_offset(self.path / MAPS) + a * size
        with (self.path / MAPS).open("rb", buffering=0) as fh:
            for i, r in enumerate(np.asarray(rows, dtype=np.int64)):
                out[i] = np.frombuffer(os.pread(fh.fileno(), (b - a) * size, offset + int(r) * per_row * size), dtype=DTYPE)
        return out


def open_store(path: str | Path, expect: dict | None = None) -> FeatureStore:
    """Open a complete store; with `expect` (an identity from `identity`), refuse a stale one."""
    path = Path(path)
    index_file = path / INDEX
    if not index_file.is_file() or not (path / MAPS).is_file():
        raise FileNotFoundError(f"{path}: no complete feature store here; run the features stage (dvc repro features)")
    index = json.loads(index_file.read_text())
    if expect is not None:
        diff = sorted(k for k in set(expect) | set(index) if k != "made" and expect.get(k) != index.get(k))
        if diff:
            raise StaleStoreError(f"{path}: stale feature store, differs in {diff}; rerun the features stage")
    return FeatureStore(path=path, index=index)


# ---------------------------------------------------------------- writing


def identity(backbone: Backbone, images: Sequence[str], image_format: str, shape, height: int, width: int, prec: str,
             jitter: int = 0, compiled: bool = False, degrade: Degradation | None = None) -> dict:
    """Everything that determines a store's bytes: two stores with equal identities hold the same maps. A store
    of degraded images (`traversal.Degradation`) says so; one of images as they are has no such key (as before it)."""
    return {
        "jitter": jitter,
        "version": FORMAT_VERSION,
        **backbone.identity(),
        "height": height,
        "width": width,
        "precision": prec,
        "compiled": compiled,  # torch.compile (features.compile): the same maps to ~2e-6, not the same bytes
        # leading layers the fast path keeps in fp32 (EfficientNet-Lite's first ones): they change the maps
        "fp32_steps": getattr(backbone.trunk, "fp32_steps", 0) if prec != "fp32" else 0,
        "dtype": np.dtype(DTYPE).name,
        "shape": [len(images), *shape],
        "image_format": image_format,
        **({"degrade": degrade.label} if degrade else {}),
        "images": list(images),
    }


def prune(root: str | Path, keep: Sequence[str | Path]) -> list[Path]:
    """Remove everything under `root` that is not one of the `keep` stores (old configurations, partials)."""
    root, keep = Path(root), {Path(k).resolve() for k in keep}
    removed = []
    for store_dir in sorted(root.glob("*/*")):  # stores and .partial folders
        if store_dir.is_dir() and store_dir.resolve() not in keep:
            shutil.rmtree(store_dir)
            removed.append(store_dir)
    for d in root.glob("*"):
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()
    return removed


def store_name(backbone: str, height: int, width: int) -> str:
    """Folder of a backbone's stores under the features root, e.g. `efficientnet_lite0-480x640`. Each backbone
    is listed once in params, so this is unique; its weights are recorded (and checked) in each index."""
    return f"{backbone}-{height}x{width}"


def store_dir(root: str | Path, backbone_params, features_params) -> Path:
    """Folder holding one backbone configuration's stores (one sub-folder per traversal)."""
    fp = features_params
    return Path(root) / store_name(backbone_params.name, fp.height, fp.width)


def open_stores(root: str | Path, backbone_params, features_params, names) -> dict[str, FeatureStore]:
    """The complete stores of one backbone configuration, by store name (see `store_names`)."""
    folder, fp = store_dir(root, backbone_params, features_params), features_params
    stores = {n: open_store(folder / n) for n in names}
    for n, st in stores.items():
        got = (st.index["backbone"], st.index["height"], st.index["width"])
        if got != (backbone_params.name, fp.height, fp.width):
            asked = (backbone_params.name, fp.height, fp.width)
            raise StaleStoreError(f"{st.path}: holds {got}, params ask for {asked}; rerun the features stage")
    return stores


JITTER = "~jitter"  # store name suffix of the k-th colour-jittered copy of a traversal's training images


def store_names(split, jitter_copies: int = 0) -> list[str]:
    """The stores of a split: one per traversal in use (the features stage's), then the k-th jittered copy of each
    traversal's training images (`<traversal>~jitter<k>`) for k = 1 .. jitter_copies (a recipe with jitter's, made
    by the train stage: train.deferred_jitter)."""
    used = list(split.used())
    jittered = [f"{n}{JITTER}{k}" for k in range(1, jitter_copies + 1) for n in used if (split.regions[n] == "train").any()]
    return used + jittered
