"""Load and validate `params.yaml` once, for every notebook and script.

An unknown key, a wrong type or an out-of-range value stops with a `ParamsError` that names the key,
the value and what is allowed, before any work is done. The sections mirror the pipeline's stages, one module of
this package each (data.py, demo.py, split.py, features.py, train.py, evaluate.py, report.py); `Params` composes them
and checks what crosses sections.
"""
from __future__ import annotations

from pathlib import Path

import yaml
from pydantic import ValidationError, model_validator

from .data import DataParams, DegradeParams, TestDatasetParams, TraversalParams  # noqa: F401
from .demo import DemoParams, DemoTraversal  # noqa: F401
from .evaluate import EvaluateParams
from .features import BackboneParams, FeaturesParams  # noqa: F401
from .report import DifferenceParams, ReportParams, SideParams  # noqa: F401
from .section import ParamsError, Section
from .split import LIT_QUERY, REGION_DATABASE, PairParams, Shares, SplitParams  # noqa: F401
from .train import ExtraRun, RecipeRun, TrainConfig, TrainParams  # noqa: F401

DEFAULT_PATH = Path("params.yaml")


class Params(Section):
    data: DataParams
    demo: DemoParams
    split: SplitParams
    features: FeaturesParams
    train: TrainParams
    evaluate: EvaluateParams
    report: ReportParams

    @model_validator(mode="after")
    def _names_exist(self):
        main = [t.name for t in self.data.traversals]
        names = [t.name for t in self.data.all_traversals()]
        dataset_of = {t.name: "data" for t in self.data.traversals} | {
            t.name: f"data.test_datasets[{i}]" for i, d in enumerate(self.data.test_datasets) for t in d.traversals}
        if self.split.reference is not None and self.split.reference not in main:
            raise ValueError(f"split.reference={self.split.reference!r} is not in data.traversals {main}")
        for i, p in enumerate(self.split.pairs):
            for role, name in (("database", p.database_traversal), ("query", p.query_traversal)):
                if name not in names:
                    raise ValueError(
                        f"split.pairs[{i}].{role}={getattr(p, role)!r} is not in data.traversals or "
                        f"data.test_datasets[*].traversals {names}"
                        + (f" (a database may end in {REGION_DATABASE}: the query region's frames only)" if role == "database" else
                           f" (a query may end in {LIT_QUERY}: dark frames left out)")
                    )
            db, q = p.database_traversal, p.query_traversal
            if db == q:
                raise ValueError(f"split.pairs[{i}] uses {db!r} as both database and query")
            if dataset_of[db] != dataset_of[q]:
                raise ValueError(
                    f"split.pairs[{i}] matches {q!r} ({dataset_of[q]}) against {db!r} "
                    f"({dataset_of[db]}); a pair's traversals must come from the same dataset"
                )
            if p.database != db and dataset_of[db] != "data":
                raise ValueError(f"split.pairs[{i}].database={p.database!r}: an evaluation-only dataset has no regions; "
                                 f"use {db!r} (its whole traversal)")
        pair_names = [p.name for p in self.split.pairs]
        if len(set(pair_names)) < len(pair_names):
            raise ValueError(f"split.pairs names a pair twice: {pair_names}")
        for k in self.report.paper_datasets:
            if k not in pair_names:
                raise ValueError(f"report.paper_datasets names {k!r}, which is not a pair of split.pairs {pair_names}")
        for i, d in enumerate(self.report.differences):
            for side in ("a", "b"):
                if getattr(d, side).pair not in pair_names:
                    raise ValueError(f"report.differences[{i}].{side}.pair={getattr(d, side).pair!r} is not a pair of "
                                     f"split.pairs {pair_names}")
        if self.report.ablation_pair not in pair_names:
            raise ValueError(f"report.ablation_pair={self.report.ablation_pair!r} is not a pair of split.pairs {pair_names}")
        cached = [b.name for b in self.features.backbones]
        for i, r in enumerate(self.train.recipes):
            if r.jitter and self.features.jitter_copies < 1:
                raise ValueError(f"train.recipes[{i}] ({r.recipe}) trains on colour-jittered copies, but "
                                 f"features.jitter_copies is 0; set it to the number of copies to cache (e.g. 4)")
        for where, b in [("train.backbones", b) for b in self.train.backbones] + [
                (f"train.extra[{i}].backbone", e.backbone) for i, e in enumerate(self.train.extra)] + [
                (f"train.recipes[{i}].backbone", r.backbone) for i, r in enumerate(self.train.recipes)]:
            if b not in cached:
                raise ValueError(f"{where} names {b!r}, which is not in features.backbones {cached}; add it there")
        return self

    @model_validator(mode="after")
    def _grids_fit_the_cae(self):
        """Every trained backbone's map at features.height x width must fit the kernels of its CAE variants."""
        from ..models.backbones import output_shape
        from ..models.cae import plan_for, smallest_grid

        fp = self.features
        for b, v in sorted({(r[0], r[4]) for r in self.train.runs()}):
            _, h, w = output_shape(b, fp.height, fp.width)
            need = smallest_grid(plan_for((h, w), v))
            if h < need[0] or w < need[1]:
                raise ValueError(
                    f"features.height x width = {fp.height}x{fp.width} gives {b} a {h}x{w} map, too small for "
                    f"the CAE ({v}) which needs at least {need[0]}x{need[1]}; raise features.height/width"
                )
        return self


RENAMED = {"train.seed": "replaced by train.seeds, a list (one CAE per seed), e.g. seeds: [43]"}


def _format(err: ValidationError, source: str) -> str:
    lines = [f"{source}: {err.error_count()} problem(s):"]
    for e in err.errors():
        key = ".".join(str(x) for x in e["loc"]) or "(top level)"
        if e["type"] == "extra_forbidden":
            hint = RENAMED.get(key, "check its spelling against the stage's section")
            lines.append(f"  - {key}: unknown key (value {e['input']!r}); {hint}")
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
