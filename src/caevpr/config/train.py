"""params.yaml's `train` section: the CAE configurations trained and how, and `TrainConfig`, one of them."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pydantic import Field, field_validator, model_validator

from ..models.cae import VARIANTS
from ..models.cae_name import CAEName
from .section import BackboneName, ParamsError, Section, no_duplicates

Variant = Literal[VARIANTS]  # the CAE variants models/cae.py plans


class ExtraRun(Section):
    """One CAE trained besides the lists' combinations: another seed of one configuration, or one ablation."""

    backbone: BackboneName
    d1: int = Field(ge=1)
    d2: int = Field(ge=1)
    d3: int = Field(ge=1)
    variant: Variant = "c1"
    seed: int = Field(ge=0)

    @property
    def key(self) -> tuple:
        return (self.backbone, self.d1, self.d2, self.d3, self.variant, self.seed)


class RecipeRun(ExtraRun):
    """One CAE trained with a recipe of its own (the authors' code's, say: batch 128, 50 epochs, colour jitter)
    besides the lists' and `extra`'s, one stage each (train_recipe@0, ...). Its name goes into the CAE's
    (`<backbone>_<d1>-<d2>-<d3>_<variant>_<recipe>_s<seed>`); unset values are train's."""

    recipe: str = Field(min_length=1, pattern=r"^[a-z0-9]+$", description="the recipe's name, e.g. authors")
    epochs: int | None = Field(default=None, ge=1, le=10_000)
    batch_size: int | None = Field(default=None, ge=2, le=65_536)
    lr: float | None = Field(default=None, gt=0.0, le=1.0)
    jitter: bool = Field(default=False, description="each epoch, each training map is one of features.jitter_copies "
                                                    "colour-jittered copies, drawn anew (mapsets.JitterDraw)")

    @property
    def key(self) -> tuple:
        return (*super().key, self.recipe)


class TrainParams(Section):
    """The CAE configurations trained (every combination of the lists, and `extra`) and how (src/caevpr/stages/train.py)."""

    backbones: list[BackboneName] = Field(min_length=1, description="each must be in features.backbones")
    d1: list[int] = Field(min_length=1)
    d2: list[int] = Field(min_length=1)
    d3: list[int] = Field(min_length=1, description="descriptor = d3 x 4 x 8 on the paper's grids")
    variants: list[Variant] = Field(min_length=1)
    epochs: int = Field(ge=1, le=10_000)
    batch_size: int = Field(ge=2, le=65_536)
    lr: float = Field(gt=0.0, le=1.0)
    seeds: list[int] = Field(min_length=1, description="one CAE per seed of every configuration (the authors': 43)")
    eval_every: int = Field(ge=1, description="validation Recall@1/5 every this many epochs")
    fast: bool = Field(description="bfloat16 autocast for the CAE's forward pass where the hardware has bf16")
    device: Literal["auto", "cpu", "cuda"] = "auto"
    processes: int = Field(default=1, ge=1, le=1024, description="> 1: DistributedDataParallel in this many processes (torchrun)")
    extra: list[ExtraRun] = Field(
        default_factory=list,
        description="CAEs trained besides every combination of the lists, one stage each (train_extra@0, ...): "
                    "e.g. more seeds of the main configuration only")
    recipes: list[RecipeRun] = Field(
        default_factory=list,
        description="CAEs trained with their own batch size, epochs, learning rate or colour jitter, one stage each "
                    "(train_recipe@0, ...)")

    def recipe_for(self, name: str) -> "TrainParams":
        """These params as the recipe `name` trains (its epochs, batch size and learning rate); "" gives them as they are."""
        if not name:
            return self
        r = next((r for r in self.recipes if r.recipe == name), None)
        if r is None:
            raise ParamsError(f"train.recipes has no recipe {name!r}; it has {[r.recipe for r in self.recipes]}")
        return self.model_copy(update={k: getattr(r, k) for k in ("epochs", "batch_size", "lr") if getattr(r, k) is not None})

    def jitters(self, name: str) -> bool:
        """Whether recipe `name` trains on colour-jittered copies (mapsets.JitterDraw)."""
        return any(r.recipe == name and r.jitter for r in self.recipes)

    def runs(self) -> list[tuple]:
        """(backbone, d1, d2, d3, variant, seed) of every CAE trained (the lists' combinations, then `extra`), then
        (backbone, d1, d2, d3, variant, seed, recipe) of each of `recipes`: the arguments of params.TrainConfig."""
        from itertools import product

        return [*product(self.backbones, self.d1, self.d2, self.d3, self.variants, self.seeds), *(e.key for e in self.extra),
                *(r.key for r in self.recipes)]

    @model_validator(mode="after")
    def _extra_runs_are_new(self):
        runs = self.runs()
        for i, e in enumerate(self.extra):
            if runs.index(e.key) < len(runs) - len(self.recipes) - len(self.extra) + i:
                raise ValueError(f"train.extra[{i}] {e.model_dump()} is already trained (by the lists or an earlier "
                                 f"entry of train.extra); remove it or change its seed")
        names = [r.recipe for r in self.recipes]
        for i, r in enumerate(self.recipes):
            if runs.count(r.key) > 1:
                raise ValueError(f"train.recipes[{i}] {r.model_dump()} is listed twice; remove one or change its seed")
            if names.count(r.recipe) > 1 and r.model_dump(include={"epochs", "batch_size", "lr", "jitter"}) != next(
                    x for x in self.recipes if x.recipe == r.recipe).model_dump(include={"epochs", "batch_size", "lr", "jitter"}):
                raise ValueError(f"train.recipes[{i}]: recipe {r.recipe!r} is given twice with different settings; "
                                 f"one name, one recipe")
        return self

    @field_validator("d1", "d2", "d3")
    @classmethod
    def _positive_unique(cls, v, info):
        bad = [x for x in v if x < 1]
        if bad:
            raise ValueError(f"channel widths must be at least 1, got {bad}")
        return no_duplicates(f"train.{info.field_name}", v)

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, v):
        bad = [x for x in v if x < 0]
        if bad:
            raise ValueError(f"seeds must be at least 0, got {bad}")
        return no_duplicates("train.seeds", v)

    @field_validator("backbones", "variants")
    @classmethod
    def _unique(cls, v, info):
        return no_duplicates(f"train.{info.field_name}", v)




@dataclass(frozen=True)
class TrainConfig:
    """One configuration of the sweep: backbone, CAE shape and the seed of its initialisation and sample order."""

    backbone: str
    d1: int
    d2: int
    d3: int
    variant: str = "c1"
    seed: int = 43
    recipe: str = ""  # a recipe of train.recipes (its own epochs, batch size, colour jitter); "": train's own

    @property
    def cae_name(self) -> CAEName:
        return CAEName(self.backbone, self.d1, self.d2, self.d3, self.variant, self.recipe, self.seed)

    @property
    def name(self) -> str:
        """Its model folder's, metrics' and stage's name (models/cae_name.py)."""
        return str(self.cae_name)
