"""params.yaml's `data` section: the dataset that is split and the evaluation-only ones, as their readers read them."""
from __future__ import annotations

from pydantic import Field, model_validator

from .section import Section

# the layouts are datasets/registry.py's readers, checked where a dataset is read (the split stage, `caevpr config`):
# not here, so that the stages that load params without reading a dataset (training) do not depend on the readers
KIND_DESCRIPTION = "a dataset layout of datasets/registry.py (READERS)"


class TraversalParams(Section):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$", description="the traversal's name in tables and file names")
    condition: str = Field(min_length=1, description="appearance condition, a label for tables")
    folder: str | None = Field(default=None, min_length=1, description="its folder under root (default: name; see the reader)")


def _unique_traversals(traversals: list[TraversalParams]) -> list[TraversalParams]:
    names = [t.name for t in traversals]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"traversal names must be unique across data and data.test_datasets; repeated: {dup}")
    return traversals


class DegradeParams(Section):
    """Turn a dataset's images into what the Nordland copy here is (`traversal.Degradation`): what thumbnails cost
    where full frames exist. The same folders can be listed twice, full and degraded, under other names."""

    width: int = Field(default=64, ge=8, le=4096)
    height: int = Field(default=32, ge=8, le=4096)
    grayscale: bool = True

    def degradation(self):
        from ..datasets.traversal import Degradation

        return Degradation(self.width, self.height, self.grayscale)


class TestDatasetParams(Section):
    """An evaluation-only dataset: all its images are test images (the paper's Nordland and UACampus)."""

    kind: str = Field(min_length=1, description=KIND_DESCRIPTION)
    root: str = Field(min_length=1)
    environment: str = "unknown"
    degrade: DegradeParams | None = Field(default=None, description="null: the images as they are")
    traversals: list[TraversalParams] = Field(min_length=2)


class DataParams(Section):
    """Which datasets the split and later stages read (never written to); readers: src/caevpr/datasets/registry.py."""

    kind: str = Field(default="robotcar_sdk", min_length=1, description=KIND_DESCRIPTION)
    root: str = Field(min_length=1)
    environment: str = "urban"
    skip_unreadable: bool = False
    degrade: DegradeParams | None = Field(default=None, description="null: the images as they are")
    traversals: list[TraversalParams] = Field(min_length=2)
    test_datasets: list[TestDatasetParams] = Field(default_factory=list, description="evaluation-only datasets")

    @model_validator(mode="after")
    def _unique_names(self):
        _unique_traversals(self.traversals + [t for d in self.test_datasets for t in d.traversals])
        return self

    def all_traversals(self) -> list[TraversalParams]:
        return self.traversals + [t for d in self.test_datasets for t in d.traversals]

    def describe(self) -> str:
        """Every dataset read, for captions and figure titles: `root (environment)`, evaluation-only ones marked."""
        extra = ", ".join(f"{d.root} ({d.environment})" for d in self.test_datasets)
        return f"{self.root} ({self.environment})" + (f"; evaluation only: {extra}" if extra else "")

    def dataset_of(self, traversal: str) -> str:
        """`root (environment)` of the dataset that holds `traversal`."""
        for d in [self, *self.test_datasets]:
            if any(t.name == traversal for t in d.traversals):
                return f"{d.root} ({d.environment})"
        raise KeyError(f"traversal {traversal!r} is in no dataset of params.yaml's data section")
