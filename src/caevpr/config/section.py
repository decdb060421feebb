"""What every section of params.yaml's schema shares: a frozen, strict pydantic model that forbids unknown keys,
the error a problem in params.yaml raises, and the names the sections share."""
from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

from ..models.backbones import ARCHITECTURES

BackboneName = Literal[tuple(ARCHITECTURES)]  # the backbones models/backbones.py registers


class ParamsError(ValueError):
    """A problem in params.yaml: the message names the key, the value and what is allowed."""


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def no_duplicates(name: str, values: list) -> list:
    """`values` if none repeats; else an error naming the list and the repeated values."""
    dup = sorted({v for v in values if values.count(v) > 1})
    if dup:
        raise ValueError(f"{name} lists {dup} more than once; each value trains one configuration")
    return values
