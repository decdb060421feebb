"""Open the dataset that `params.yaml` names (`data` section) as a list of traversals.

One entry point for every stage, so the reader, the root check and the unreadable-image policy are the
same everywhere. Datasets are only ever read.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from . import robotcar
from .data import DatasetError, Traversal
from .images import UnreadableImageError, check_readable

READERS = {"robotcar_sdk": robotcar.read_run}


@dataclass
class Dataset:
    """The traversals of a dataset, and the images that were skipped as unreadable."""

    traversals: list[Traversal]
    skipped: dict[str, str] = field(default_factory=dict)  # image path -> reason


def _drop_unreadable(trav: Traversal, skip: bool, skipped: dict) -> Traversal:
    bad = []
    for i, path in enumerate(tqdm(trav.images, desc=f"checking {trav.name}", leave=False)):
        reason = check_readable(path)
        if reason is None:
            continue
        if not skip:
            raise UnreadableImageError(
                f"{path}: unreadable image ({reason}); replace the file, or set data.skip_unreadable: true "
                f"to skip and count such images"
            )
        bad.append(i)
        skipped[path] = reason
    if not bad:
        return trav
    keep = np.setdiff1d(np.arange(len(trav)), bad)
    if len(keep) == 0:
        raise DatasetError(f"traversal {trav.name!r}: every image is unreadable")
    return trav.subset(keep)


def open_dataset(data, check_images: bool = True) -> Dataset:
    """Read every traversal listed in the `data` params; check each image is intact unless told not to."""
    root = Path(data.root)
    if not root.is_dir():
        raise DatasetError(
            f"dataset root {root} (data.root in params.yaml) does not exist; set data.root to the folder "
            f"that holds the traversals, or run the demo stage to generate the default one"
        )
    read = READERS[data.kind]
    skipped: dict[str, str] = {}
    traversals = []
    for t in data.traversals:
        trav = read(root, t.name, t.condition)
        if check_images:
            trav = _drop_unreadable(trav, data.skip_unreadable, skipped)
        traversals.append(trav)
    return Dataset(traversals=traversals, skipped=skipped)
