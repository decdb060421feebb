"""params.yaml's `demo` section: the synthetic town the default run renders (datasets/town.py)."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .section import Section

DemoCondition = Literal["sun_cloud", "night", "autumn", "snow"]


class DemoTraversal(Section):
    name: str = Field(min_length=1)
    condition: DemoCondition


class DemoParams(Section):
    """Size and randomness of the synthetic demo town (see src/caevpr/datasets/town.py)."""

    seed: int = Field(ge=0)
    blocks: int = Field(ge=3, le=40, description="the town is blocks x blocks city blocks")
    block_m: float = Field(ge=30.0, le=300.0)
    street_m: float = Field(ge=8.0, le=40.0)
    route_m: float = Field(gt=0.0)
    frame_m: float = Field(gt=0.0, description="metres driven between rendered frames")
    width: int = Field(ge=32, le=4096)
    height: int = Field(ge=32, le=4096)
    gps_noise_m: float = Field(ge=0.0, le=10.0)
    traversals: list[DemoTraversal] = Field(min_length=1)

    @model_validator(mode="after")
    def _route_fits(self):
        edges = 2 * (self.blocks - 1) * (self.blocks - 2)  # streets between interior intersections
        if self.route_m > 0.6 * edges * self.block_m:
            raise ValueError(
                f"route_m={self.route_m} does not fit a {self.blocks}x{self.blocks} town of "
                f"{self.block_m} m blocks; use at most {0.6 * edges * self.block_m:.0f} m or more blocks"
            )
        if self.frame_m * 10 > self.route_m:
            raise ValueError(f"frame_m={self.frame_m} gives fewer than 10 frames on a {self.route_m} m route")
        names = [t.name for t in self.traversals]
        if len(set(names)) != len(names):
            raise ValueError(f"demo traversal names must be unique, got {names}")
        return self
