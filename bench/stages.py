"""Seconds of every rendered stage notebook of a run (papermill's durations in reports/0*.ipynb), per notebook
and per stage: the stage timing that bench/pipeline.sh and bench/miniature.py print.
Usage: python bench/stages.py [REPORTS_DIR, default reports]
"""
from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from caevpr.run.provenance import duration

STAGES = {"00": "demo", "01": "split", "02": "features", "03": "training", "04": "PCA baselines",
          "05": "evaluation", "06": "report"}


def stage_seconds(reports: str | Path) -> pd.DataFrame:
    """One row per rendered notebook: its name, the stage it belongs to (by its number) and its seconds."""
    rows = [{"notebook": nb.stem, "stage": STAGES.get(nb.stem[:2], nb.stem),
             "seconds": duration(nb)}
            for nb in sorted(Path(reports).glob("0*.ipynb"))]
    if not rows:
        raise SystemExit(f"no rendered stage notebooks (0*.ipynb) in {reports}: run dvc repro there first")
    return pd.DataFrame(rows)


def by_stage(seconds: pd.DataFrame) -> pd.DataFrame:
    """Seconds and notebook count per stage, in pipeline order."""
    return (seconds.groupby("stage", sort=False)["seconds"].agg(["sum", "count"])
            .rename(columns={"sum": "seconds", "count": "notebooks"}).round(1))


if __name__ == "__main__":
    table = stage_seconds(sys.argv[1] if len(sys.argv) > 1 else "reports")
    print(table.round(1).to_markdown(index=False))
    print()
    print(by_stage(table).to_markdown())
    print(f"\nstage notebooks in all: {table['seconds'].sum():.0f} s")
