"""params.yaml's `evaluate` section: the descriptor methods scored on every test pair, and how."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from ..models.pooling import POOLINGS
from .section import Section, no_duplicates


class EvaluateParams(Section):
    """Descriptor methods scored on every test pair, and how (src/caevpr/methods/registry.py, stages/evaluate.py, stages/baselines.py)."""

    recall_at: list[int] = Field(min_length=1, description="Recall@N for these N (the paper: 1, 5, 10)")
    keep_top: int = Field(ge=1, le=100, description="retrievals saved per query, for the examples figure")
    chunk: int = Field(ge=16, le=65_536, description="rows per chunk of the nearest-neighbour search (memory bound)")
    histogram_bins: int = Field(ge=10, le=10_000)
    raw: bool = Field(description="score the raw backbone map (flattened, L2-normalised)")
    pooling: list[Literal[POOLINGS]] = Field(default_factory=list)
    gem_p: float = Field(default=3.0, gt=0.0, le=100.0)
    pca_dims: list[int] = Field(default_factory=list, description="PCA and PCA-whitening to these dimensions")
    equal_dim: bool = Field(default=True, description="also PCA and PCA-whitening at every trained CAE's dimension")
    whiten_caes: bool = Field(default=True, description="also every c1 CAE's codes PCA-whitened (fitted on its training-region "
                                                        "descriptors) at its dimension and at 1024 (beyond the paper)")
    netvlad: str | None = Field(default=None, description="a Pitts30k NetVLAD checkpoint (OpenIBL); null: row reported as not available")

    @field_validator("recall_at", "pca_dims")
    @classmethod
    def _positive_unique_sorted(cls, v, info):
        if any(x < 1 for x in v):
            raise ValueError(f"values must be at least 1, got {v}")
        return sorted(no_duplicates(f"evaluate.{info.field_name}", v))
