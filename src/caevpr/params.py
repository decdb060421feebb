"""Load and validate `params.yaml` once, for every notebook and script.

An unknown key, a wrong type or an out-of-range value stops with a `ParamsError` that names the key,
the value and what is allowed, before any work is done. The sections mirror the pipeline's stages.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

DEFAULT_PATH = Path("params.yaml")

DemoCondition = Literal["sun_cloud", "night", "autumn", "snow"]
DatasetKind = Literal["robotcar_sdk"]
Region = Literal["train", "val", "test"]


class ParamsError(ValueError):
    """A problem in params.yaml: the message names the key, the value and what is allowed."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class TraversalParams(_Section):
    name: str = Field(min_length=1, description="folder name of the traversal under data.root")
    condition: str = Field(min_length=1, description="appearance condition, a label for tables")


class DataParams(_Section):
    """Which dataset the split and later stages read (never written to)."""

    kind: DatasetKind = "robotcar_sdk"
    root: str = Field(min_length=1)
    environment: str = "urban"
    skip_unreadable: bool = False
    traversals: list[TraversalParams] = Field(min_length=2)

    @field_validator("traversals")
    @classmethod
    def _unique_names(cls, v):
        names = [t.name for t in v]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"traversal names must be unique; repeated: {dup}")
        return v


class DemoTraversal(_Section):
    name: str = Field(min_length=1)
    condition: DemoCondition


class DemoParams(_Section):
    """Size and randomness of the synthetic demo town (see src/caevpr/demo.py)."""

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


class Shares(_Section):
    train: float = Field(gt=0.0, lt=1.0)
    val: float = Field(gt=0.0, lt=1.0)
    test: float = Field(gt=0.0, lt=1.0)

    @model_validator(mode="after")
    def _sum_to_one(self):
        total = self.train + self.val + self.test
        if abs(total - 1.0) > 1e-6:
            raise ValueError(f"train + val + test must be 1, got {total:g}")
        return self


class PairParams(_Section):
    database: str = Field(min_length=1)
    query: str = Field(min_length=1)


class SplitParams(_Section):
    """Non-overlapping regions and the evaluation pairs (src/caevpr/split.py)."""

    reference: str | None = None
    sampling_m: float = Field(gt=0.0)
    radius_m: float = Field(gt=0.0)
    buffer_m: float = Field(ge=0.0)
    shares: Shares
    frame_window: int = Field(ge=0, description="frame-indexed data: correct within this many frames")
    frame_gap: int = Field(ge=0, description="frame-indexed data: frames left out between regions")
    pairs: list[PairParams] = Field(min_length=1)


class Params(_Section):
    data: DataParams
    demo: DemoParams
    split: SplitParams

    @model_validator(mode="after")
    def _names_exist(self):
        names = [t.name for t in self.data.traversals]
        if self.split.reference is not None and self.split.reference not in names:
            raise ValueError(f"split.reference={self.split.reference!r} is not in data.traversals {names}")
        for i, p in enumerate(self.split.pairs):
            for role in ("database", "query"):
                if getattr(p, role) not in names:
                    raise ValueError(
                        f"split.pairs[{i}].{role}={getattr(p, role)!r} is not in data.traversals {names}"
                    )
            if p.database == p.query:
                raise ValueError(f"split.pairs[{i}] uses {p.database!r} as both database and query")
        return self


def _format(err: ValidationError, source: str) -> str:
    lines = [f"{source}: {err.error_count()} problem(s):"]
    for e in err.errors():
        key = ".".join(str(x) for x in e["loc"]) or "(top level)"
        if e["type"] == "extra_forbidden":
            lines.append(f"  - {key}: unknown key (value {e['input']!r}); check its spelling against the stage's section")
        elif e["type"] == "missing":
            lines.append(f"  - {key}: required key is missing")
        else:
            msg = e["msg"].removeprefix("Value error, ")
            value = e.get("input")
            shown = "" if isinstance(value, dict) else f" = {value!r}"
            lines.append(f"  - {key}{shown}: {msg}")
    return "\n".join(lines)


def parse(raw: dict, source: str = "params") -> Params:
    """Validate an already-loaded params mapping; raise ParamsError naming every bad key."""
    if not isinstance(raw, dict):
        raise ParamsError(f"{source}: expected a mapping of stage sections, got {type(raw).__name__}")
    try:
        return Params.model_validate(raw)
    except ValidationError as err:
        raise ParamsError(_format(err, source)) from None


def load(path: str | Path = DEFAULT_PATH) -> Params:
    """Read and validate a params file (default: ./params.yaml)."""
    path = Path(path)
    if not path.is_file():
        raise ParamsError(f"{path}: params file not found (run from the repository root)")
    with path.open() as fh:
        raw = yaml.safe_load(fh)
    return parse(raw, str(path))
