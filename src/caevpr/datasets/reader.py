"""What a dataset reader is: a `Reader` of one layout (`data.kind`), with one signature, `read(root, specs) ->
Reading`, and the folders and files it expects (one module of this package per layout; `registry` lists them); and
the `Dataset` the registry opens from them, which the split reads without depending on any reader."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .traversal import GroundTruth, Traversal


@dataclass
class Reading:
    """What a reader returns: the traversals, and where the dataset gives them, regions or a ground-truth matrix."""

    traversals: list[Traversal]
    regions: dict[str, np.ndarray] | None = None  # traversal -> region per image (the authors' RobotCar csv)
    ground_truth: list[GroundTruth] = field(default_factory=list)


class Reader:
    """One dataset layout, as distributed. A subclass sets `kind` and `read`s the traversals `specs` (the params'
    `traversals`: name, condition, folder) under `root`, only ever reading; `expected` says what it needs there."""

    kind: str = ""

    def read(self, root: Path, specs) -> Reading:
        raise NotImplementedError

    def expected(self, root: Path, specs) -> list[Path]:
        """The folders and files under `root` that reading `specs` needs (checked by `caevpr config` up front):
        by default each traversal's folder, `<root>/<folder or name>`."""
        return [root / (s.folder or s.name) for s in specs]


@dataclass
class Dataset:
    """Every traversal the stages use, with what the datasets say about regions and ground truth."""

    traversals: list[Traversal]
    skipped: dict[str, str] = field(default_factory=dict)  # image path -> reason it was skipped as unreadable
    regions: dict[str, np.ndarray] | None = None  # given by the split dataset (authors' RobotCar), else computed
    ground_truth: list[GroundTruth] = field(default_factory=list)
    test_only: set[str] = field(default_factory=set)  # traversals of evaluation-only datasets
    environment: dict[str, str] = field(default_factory=dict)  # traversal -> environment (Table 1)
