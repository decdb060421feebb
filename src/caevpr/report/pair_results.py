"""TODO"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..methods.registry import slug


@dataclass
class PairResults:
    """What the evaluation stage saved for one pair."""

    name: str
    summary: dict  # metrics.json
    pr: pd.DataFrame
    distances: pd.DataFrame
    retrievals: pd.DataFrame
    first_correct: pd.DataFrame | None = None  # method, query, rank of the first correct match (0: none); and
    # top1_correct, top1_similarity (full float32 precision) in results saved since block bootstraps
    validation: dict | None = None  # validation.json: every method's R@N and AP on the pair's validation queries

    @property
    def label(self) -> str:
        return self.summary["label"]

    @property
    def plan(self):
        """How this pair's queries are resampled (stats.BlockPlan, as the evaluation saved it)."""
        from ..retrieval.stats import BlockPlan

        return BlockPlan.of_dict(self.summary.get("bootstrap"))


def load(eval_dir: str | Path, plots_dir: str | Path, pair_names: list[str]) -> dict[str, PairResults]:
    """The saved results of the given pairs (in that order); a missing pair names the stage to run."""
    out = {}
    for name in pair_names:
        folder, plots = Path(eval_dir) / name, Path(plots_dir) / name
        if not (folder / "metrics.json").is_file():
            raise FileNotFoundError(f"{folder}: no evaluation results; run dvc repro (the evaluate stage of pair {name})")
        summary = json.loads((folder / "metrics.json").read_text())
        if (plots / "pr.csv").is_file():
            pr = pd.read_csv(plots / "pr.csv").drop(columns=["method", "order"]).rename(columns={"name": "method"})
            dist = pd.read_csv(plots / "distances.csv").drop(columns="method").rename(columns={"name": "method"})
        else:  # results saved before 2026-12-18: one file per method (and kind of match)
            pr, dist = [], []
            for method in summary["methods"]:
                pr.append(pd.read_csv(plots / "pr" / f"{slug(method)}.csv").assign(method=method))
                t, f = (pd.read_csv(plots / "distances" / f"{slug(method)}__{k}.csv") for k in ("true", "false"))
                dist.append(pd.DataFrame({"method": method, "distance": t["distance"], "true": t["count"], "false": f["count"]}))
            pr, dist = pd.concat(pr), pd.concat(dist)
        ranks = next((f for f in (folder / "per_query.csv", folder / "first_correct.csv") if f.is_file()), None)
        val = folder / "validation.json"
        out[name] = PairResults(name=name, summary=summary, pr=pr, distances=dist,
                                retrievals=pd.read_csv(folder / "retrievals.csv"),
                                first_correct=pd.read_csv(ranks) if ranks else None,
                                validation=json.loads(val.read_text()) if val.is_file() else None)
    return out


def scores(results: dict[str, PairResults]) -> pd.DataFrame:
    """One row per (pair, method) with every saved number, and the method's kind, backbone, group (the name
    without a CAE's seed) and shape (a CAE's `128-128-128_c1`)."""
    rows = []
    for r in results.values():
        for method, m in r.summary["methods"].items():  # kind, backbone, group and seed as the evaluation saved them
            row = {"pair": r.name, "Dataset": r.label, "method": method, **m}
            row["shape"] = row["group"][len(m["kind"]) + len(m["backbone"]) + 2:]
            rows.append(row)
    return pd.DataFrame(rows)


def weights_identities(results: dict[str, PairResults]) -> dict[str, str]:
    """backbone -> the identity of its weights (e.g. `folder:<name>:sha256=...`), as the evaluation recorded it."""
    return {b: w for r in results.values() for b, w in r.summary.get("weights", {}).items()}


def top1(r: PairResults, method: str) -> tuple[np.ndarray, np.ndarray]:
    """A method's top-1 decision per query of a pair (correct?, cosine similarity), in query order: from the
    per-query file at full float32 precision, or from the retrievals of results saved before it (6 digits)."""
    fc = r.first_correct
    if fc is not None and "top1_similarity" in fc:
        t = fc[fc["method"] == method]
        return t["top1_correct"].to_numpy(bool), t["top1_similarity"].to_numpy(np.float64)
    t = r.retrievals[(r.retrievals["method"] == method) & (r.retrievals["rank"] == 1)]
    return t["correct"].to_numpy(bool), t["similarity"].to_numpy(np.float64)


def validation_sources(results: dict[str, PairResults]) -> dict[str, str]:
    """pair -> the pair whose validation queries choose its rivals: its own, or for a pair without validation
    queries (an evaluation-only dataset) the first pair that has them (the training dataset's); pairs of results
    saved without validation are left out (no rival is chosen for them)."""
    own = [n for n, r in results.items() if r.validation is not None]
    return {n: (n if n in own else own[0]) for n in results if own}
