"""The run in a few lines: per pair the CAE against its raw map and the PCA it is compared with, R@1 with 95%
intervals, then the claims' verdicts and where the full results are. Printed at the end of the report stage
(on the terminal that ran `dvc repro`) and shown at the top of the landing page, from the same saved results.
"""
from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from .claims import largest_caes


@dataclass(frozen=True)
class Score:
    """One method's R@1 on one pair, with its 95% interval over the queries (NaN where none was saved)."""

    label: str
    r1: float
    low: float
    high: float

    def value(self) -> str:
        interval = "" if pd.isna(self.low) else f" [{self.low:.3f}, {self.high:.3f}]"
        return f"R@1 {self.r1:.3f}{interval}"


@dataclass(frozen=True)
class PairLine:
    """The headline CAE of one pair and backbone beside its raw map and its PCA rival (see report.comparisons)."""

    dataset: str
    cae: Score
    raw: Score | None
    pca: Score | None

    def lines(self) -> list[str]:
        """The pair's name, then a line per method: label and R@1 with its interval, aligned."""
        scores = [s for s in (self.cae, self.raw, self.pca) if s is not None]
        width = max(len(s.label) for s in scores)
        return [f"{self.dataset}:"] + [f"    {s.label:<{width}}  {s.value()}" for s in scores]


@dataclass(frozen=True)
class Summary:
    """What the run found, as the report stage prints it and the landing page shows it first."""

    pairs: list[PairLine]
    verdicts: list[tuple[str, str]]  # (verdict, claim)
    landing: str

    def lines(self) -> list[str]:
        out = ["Summary (R@1 on the test queries, 95% intervals):"]
        out += [f"  {line}" for p in self.pairs for line in p.lines()] or ["  no CAE was evaluated"]
        counts = pd.Series([v for v, _ in self.verdicts]).value_counts()
        out.append("The paper's claims: " + ", ".join(f"{v} {n}" for v, n in counts.items()))
        width = max((len(v) for v, _ in self.verdicts), default=0)
        out += [f"  {v:<{width}}  {c}" for v, c in self.verdicts]
        out.append(f"All tables, figures and notebooks: {self.landing}")
        return out


def _score(row: pd.Series) -> Score:
    seeds = int(row.get("seeds", 1) or 1)
    return Score(str(row["label"]) + (f", mean of {seeds} seeds" if seeds > 1 else ""), float(row["R@1"]),
                 float(row.get("R@1 low", float("nan"))), float(row.get("R@1 high", float("nan"))))


def of_run(scores: pd.DataFrame, comparisons: pd.DataFrame, verdicts: pd.DataFrame,
           landing: str = "reports/index.html") -> Summary:
    """`scores`: report.over_seeds; `comparisons`: report.comparisons; `verdicts`: claims.check."""
    pairs = []
    for _, cae in largest_caes(scores).iterrows():
        here = scores[scores["pair"] == cae["pair"]]
        raw = here[(here["kind"] == "raw") & (here["backbone"] == cae["backbone"])]
        rivals = comparisons[(comparisons["Dataset"] == cae["Dataset"]) & (comparisons["A"] == cae["label"])] \
            if len(comparisons) else comparisons
        pca = here[here["label"].isin(rivals["B"]) & here["kind"].isin(["pca", "pca_whiten"])] if len(rivals) else here.iloc[:0]
        pairs.append(PairLine(str(cae["Dataset"]), _score(cae), _score(raw.iloc[0]) if len(raw) else None,
                              _score(pca.iloc[0]) if len(pca) else None))
    return Summary(pairs, list(zip(verdicts["verdict"], verdicts["claim"])), landing)
