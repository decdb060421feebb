"""params.yaml's `report` section: which results the paper's tables and figures are drawn from, and the measured
causes of the differences from the paper."""
from __future__ import annotations

from pydantic import Field

from .section import Section


class SideParams(Section):
    """One side of a measured difference: a pair and a method on it (a method's name as in metrics.json, or a CAE
    group without its seed, e.g. `cae alexnet_caffenet 128-128-128_c1`: the mean of its seeds)."""

    pair: str = Field(min_length=1, description="a pair of split.pairs (database__query)")
    method: str = Field(min_length=1)


class DifferenceParams(Section):
    """A cause of a difference from the paper, measured as B minus A on the same queries (src/caevpr/report/differences.py)."""

    cause: str = Field(min_length=1, description="what differs, e.g. database size, thumbnails, recipe")
    a: SideParams
    b: SideParams


class ReportParams(Section):
    """Which results the paper's tables and figures are drawn from (src/caevpr/report/tables.py, report/paper_figures.py)."""

    ablation_pair: str = Field(min_length=1, description="pair (database__query) of Table 2; the paper: dbNight vs. qSnow")
    examples: int = Field(ge=1, le=20, description="queries shown in Figure 1")
    paper_datasets: dict[str, str] = Field(
        default_factory=dict,
        description="this run's pair (database__query) -> the paper's Table 3 dataset it reproduces; empty for the demo",
    )
    differences: list[DifferenceParams] = Field(
        default_factory=list,
        description="causes of the differences from the paper, each measured (reports/tables/differences.md)")
