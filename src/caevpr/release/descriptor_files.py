"""Descriptor files other tools read, by extension: `.npy` (float32 matrix) with a `.txt` image list beside it
(VPR-methods-evaluation's layout); `.h5` in hloc's global-descriptor layout (one group per image name holding
a `global_descriptor` dataset); `.faiss` (an inner-product flat index: cosine similarity on L2-normalised
rows) with a `.txt` image list. Written whole or not at all."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..run.atomic import atomic_write

SUFFIXES = (".npy", ".h5", ".faiss")


@dataclass
class DescriptorSet:
    """L2-normalised descriptors (N, D) float32 of the images named `names` (in the same order)."""

    names: list[str]
    vectors: np.ndarray

    @property
    def dim(self) -> int:
        return int(self.vectors.shape[1])


def check_suffix(path: Path) -> None:
    if path.suffix not in SUFFIXES:
        raise ValueError(f"{path}: unknown descriptor file type; the name must end in {', '.join(SUFFIXES)}")


def list_file(path: str | Path) -> Path:
    """The image list beside a `.npy` or `.faiss` descriptor file (same name, `.txt`)."""
    return Path(path).with_suffix(".txt")


def save(path: str | Path, d: DescriptorSet) -> None:
    """Write `d` to `path` by its extension (see the module docstring), each file atomically."""
    path = Path(path)
    check_suffix(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".h5":
        import h5py

        with atomic_write(path) as tmp:
            with h5py.File(tmp, "w") as fd:
                for name, v in zip(d.names, d.vectors):
                    fd.create_group(name).create_dataset("global_descriptor", data=v)
        return
    if path.suffix == ".npy":
        with atomic_write(path, needed=d.vectors.nbytes) as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, d.vectors)
    else:
        import faiss

        index = faiss.IndexFlatIP(d.dim)
        index.add(np.ascontiguousarray(d.vectors, dtype=np.float32))
        with atomic_write(path) as tmp:
            faiss.write_index(index, str(tmp))
    with atomic_write(list_file(path)) as tmp:
        Path(tmp).write_text("".join(f"{n}\n" for n in d.names))


def load(path: str | Path) -> DescriptorSet:
    """Read a descriptor file written by `save` (or by hloc, for `.h5`); a missing or broken file stops,
    naming it."""
    path = Path(path)
    check_suffix(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such descriptor file (caevpr describe writes them)")
    if path.suffix == ".h5":
        import h5py

        names, rows = [], []
        with h5py.File(path, "r") as fd:
            def visit(name, obj):
                if isinstance(obj, h5py.Dataset) and name.endswith("global_descriptor"):
                    names.append(obj.parent.name.strip("/"))
                    rows.append(obj[()].astype(np.float32))
            fd.visititems(visit)
        if not rows:
            raise ValueError(f"{path}: no global_descriptor datasets (not a global-descriptor file)")
        return DescriptorSet(names, np.stack(rows))
    listing = list_file(path)
    if not listing.is_file():
        raise FileNotFoundError(f"{listing}: the image list of {path} is missing")
    names = listing.read_text().splitlines()
    if path.suffix == ".npy":
        vectors = np.load(path).astype(np.float32)
    else:
        import faiss

        index = faiss.read_index(str(path))
        vectors = index.reconstruct_n(0, index.ntotal)
    if len(names) != len(vectors):
        raise ValueError(f"{path}: {len(vectors)} descriptors but {len(names)} names in {listing}")
    return DescriptorSet(names, vectors)
