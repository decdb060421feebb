"""A CAE configuration's name, formatted and parsed in one place: `<backbone>_<d1>-<d2>-<d3>_<variant>[_<recipe>]_s<seed>`
(efficientnet_lite0_128-128-128_c1_s43, alexnet_caffenet_128-128-128_c1_authors_s44). The train stage names its
model folder, metrics and stage by it; the methods, the tables and the measured differences read its parts back."""
from __future__ import annotations

import re
from dataclasses import dataclass

from .cae import VARIANTS

_VARIANT = "|".join(sorted(VARIANTS, key=len, reverse=True))  # c2_last before c2
_SHAPE = rf"(?P<d1>\d+)-(?P<d2>\d+)-(?P<d3>\d+)_(?P<variant>{_VARIANT})(?:_(?!s\d+$)(?P<recipe>[a-z0-9]+))?"
NAME = re.compile(rf"^(?P<backbone>.+)_{_SHAPE}(?:_s(?P<seed>\d+))?$")
SHAPE = re.compile(rf"^{_SHAPE}$")


@dataclass(frozen=True)
class CAEName:
    """The parts of a CAE's name; `seed` None for a group of seeds (the name without `_s<seed>`)."""

    backbone: str
    d1: int
    d2: int
    d3: int
    variant: str = "c1"
    recipe: str = ""  # a recipe of train.recipes (its own epochs, batch size, colour jitter); "": train's own
    seed: int | None = 43

    @property
    def widths(self) -> str:
        return f"{self.d1}-{self.d2}-{self.d3}"

    @property
    def shape(self) -> str:
        """Widths, variant and recipe, without the backbone and seed: `128-128-128_c1`, `128-128-128_c1_authors`."""
        return f"{self.widths}_{self.variant}" + (f"_{self.recipe}" if self.recipe else "")

    @property
    def plain_c1(self) -> bool:
        """The paper's encoder trained with train's own settings (not a recipe's): the headline and whitened kind."""
        return self.variant == "c1" and not self.recipe

    def __str__(self) -> str:
        return f"{self.backbone}_{self.shape}" + ("" if self.seed is None else f"_s{self.seed}")

    @classmethod
    def parse(cls, name: str) -> CAEName:
        m = NAME.match(name)
        if m is None:
            raise ValueError(f"{name!r} is not a CAE name (<backbone>_<d1>-<d2>-<d3>_<variant>[_<recipe>]_s<seed>, "
                             f"variant one of {', '.join(VARIANTS)})")
        return cls._of(m, m["backbone"], None if m["seed"] is None else int(m["seed"]))

    @classmethod
    def parse_shape(cls, shape: str, backbone: str = "") -> CAEName:
        """A shape (`128-128-128_c1`, as `shape` gives it) back into its parts, without a seed."""
        m = SHAPE.match(shape)
        if m is None:
            raise ValueError(f"{shape!r} is not a CAE shape (<d1>-<d2>-<d3>_<variant>[_<recipe>])")
        return cls._of(m, backbone, None)

    @classmethod
    def _of(cls, m: re.Match, backbone: str, seed: int | None) -> CAEName:
        return cls(backbone, int(m["d1"]), int(m["d2"]), int(m["d3"]), m["variant"], m["recipe"] or "", seed)
