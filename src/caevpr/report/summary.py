"""The run in a few lines: per pair the CAE against its raw map and its PCA rival (chosen on validation queries,
tables.pca_rival), R@1 and AP with 95% block-bootstrap intervals and the paper's value where the pair is one of
its datasets, then the claims' verdicts and
where the full results are. Printed at the end of the report stage (on the terminal that ran `dvc repro`),
shown at the top of the landing page and written as `reports/tables/headline.md` (the README's headline of a
published run), from the same saved results.
"""
from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from ..methods import registry
from .claims import largest_caes

NAN = float("nan")


def _with_interval(value: float, low: float, high: float) -> str:
    return f"{value:.3f}" + ("" if pd.isna(low) else f" [{low:.3f}, {high:.3f}]")


@dataclass(frozen=True)
class Score:
    """One method's R@1 and AP on one pair, each with its 95% interval over the queries (NaN where none was
    saved), and the paper's published R@1 and AP for its counterpart on that dataset (NaN where it has none)."""

    label: str
    r1: float
    low: float
    high: float
    ap: float = NAN
    ap_low: float = NAN
    ap_high: float = NAN
    paper_r1: float = NAN
    paper_ap: float = NAN

    def value(self) -> str:
        out = f"R@1 {_with_interval(self.r1, self.low, self.high)}"
        if not pd.isna(self.ap):
            out += f"  AP {_with_interval(self.ap, self.ap_low, self.ap_high)}"
        if not pd.isna(self.paper_r1):
            out += f"  (paper: R@1 {self.paper_r1:.3f}, AP {self.paper_ap:.3f})"
        return out

    def row(self) -> dict:
        """The score as a row of the headline table (text to 3 decimals; the paper's columns blank without one)."""
        paper = lambda v: "" if pd.isna(v) else f"{v:.3f}"  # noqa: E731
        return {"method": self.label, "R@1 [95%]": _with_interval(self.r1, self.low, self.high),
                "AP [95%]": "" if pd.isna(self.ap) else _with_interval(self.ap, self.ap_low, self.ap_high),
                "paper R@1": paper(self.paper_r1), "paper AP": paper(self.paper_ap)}


@dataclass(frozen=True)
class PairLine:
    """The headline CAE of one pair and backbone beside its raw map and its PCA rival (see tables.comparisons)."""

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
        out = ["Summary (R@1 and AP on the test queries, 95% block-bootstrap intervals; PCA rivals chosen on validation queries):"]
        out += [f"  {line}" for p in self.pairs for line in p.lines()] or ["  no CAE was evaluated"]
        counts = pd.Series([v for v, _ in self.verdicts]).value_counts()
        out.append("The paper's claims: " + ", ".join(f"{v} {n}" for v, n in counts.items()))
        width = max((len(v) for v, _ in self.verdicts), default=0)
        out += [f"  {v:<{width}}  {c}" for v, c in self.verdicts]
        out.append(f"All tables, figures and notebooks: {self.landing}")
        return out

    def table(self) -> pd.DataFrame:
        """One row per pair and method (the CAE, its raw map, its PCA rival): R@1 and AP with their intervals
        and the paper's values, as `reports/tables/headline.md` and a published run's README headline."""
        cols = ["Dataset", "method", "R@1 [95%]", "AP [95%]", "paper R@1", "paper AP"]
        rows = [{"Dataset": p.dataset, **s.row()} for p in self.pairs for s in (p.cae, p.raw, p.pca) if s is not None]
        return pd.DataFrame(rows, columns=cols)


def paper_value(row: pd.Series, dataset: str | None, table: pd.DataFrame) -> tuple[float, float]:
    """The paper's (R@1, AP) for the method of `row` (tables.over_seeds) on the paper's `dataset`, from its
    Table 3 (`table`, tables.paper_table3): its raw AlexNet/VGG16 row for a raw map, its OursA/OursV row for a
    CAE of the paper's 128-128-128 c1 configuration (tables.PAPER_METHODS); NaN for every other method, and
    where the pair is none of the paper's datasets."""
    from .tables import PAPER_METHODS

    if dataset is None:
        return NAN, NAN
    for method, (kind, backbones, _) in PAPER_METHODS.items():
        if row["kind"] == kind and row["backbone"] in backbones and (kind != "cae" or row["shape"] == "128-128-128_c1"):
            cell = table[(table["dataset"] == dataset) & (table["method"] == method)]
            if len(cell):
                return float(cell["R@1"].iloc[0]), float(cell["AP"].iloc[0])
    return NAN, NAN


def _score(row: pd.Series, dataset: str | None, table: pd.DataFrame, note: str = "") -> Score:
    seeds = int(row.get("seeds", 1) or 1)
    get = lambda c: float(row.get(c, NAN))  # noqa: E731
    return Score(str(row["label"]) + (f", mean of {seeds} seeds" if seeds > 1 else "") + note, get("R@1"),
                 get("R@1 low"), get("R@1 high"), get("AP"), get("AP low"), get("AP high"), *paper_value(row, dataset, table))


def of_run(scores: pd.DataFrame, comparisons: pd.DataFrame, verdicts: pd.DataFrame,
           landing: str = "reports/index.html", paper_datasets: dict[str, str] | None = None) -> Summary:
    """`scores`: tables.over_seeds; `comparisons`: tables.comparisons; `verdicts`: claims.check;
    `paper_datasets`: report.paper_datasets (this run's pair -> the paper's dataset, for the paper's values)."""
    from .tables import paper_table3

    table, pairs = paper_table3(), []
    for _, cae in largest_caes(scores).iterrows():
        here = scores[scores["pair"] == cae["pair"]]
        raw = here[(here["kind"] == "raw") & (here["backbone"] == cae["backbone"])]
        rivals = comparisons[(comparisons["Dataset"] == cae["Dataset"]) & (comparisons["A"] == cae["label"])] \
            if len(comparisons) else comparisons
        pca = here[here["label"].isin(rivals["B"]) & here["kind"].isin(registry.kinds("rivals"))] if len(rivals) else here.iloc[:0]
        paper = (paper_datasets or {}).get(cae["pair"])
        pairs.append(PairLine(str(cae["Dataset"]), _score(cae, paper, table),
                              _score(raw.iloc[0], paper, table) if len(raw) else None,
                              _score(pca.iloc[0], paper, table, ", chosen on validation") if len(pca) else None))
    return Summary(pairs, list(zip(verdicts["verdict"], verdicts["claim"])), landing)
