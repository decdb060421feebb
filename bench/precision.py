"""Retrieval with fast-path maps against fp32 maps: Recall@1 and AP of every method on every test pair.

The features stage's own code (`features.build`) caches the maps of every image the test pairs read (their
whole database traversals and their queries) twice in one process: in fp32, and on the fast path
(channels_last + bf16 autocast). Every method of the evaluation stage (raw map, poolings, PCA and the
trained CAEs, with the pipeline's fitted PCAs and trained models) is then scored on both on the same test
pairs, and the differences printed, per pair and over all pairs together, after how far the maps themselves
differ (relative L2 and cosine distance per image). The exit status is 1 when a difference of a pair passes
the tolerance. The maps come from the backbone in params.yaml (by default EfficientNet-Lite0 with its real
ImageNet weights from PyPI). The split, PCAs and CAEs are the pipeline's: they are made first with `dvc
repro train baselines` where missing. After `caevpr config configs/nordland.yaml && dvc repro` it
checks the real Nordland test pair instead.
Usage: python bench/precision.py [--params params.yaml] [--dir /tmp/caevpr-precision] [--tolerance 0.01]
"""
from __future__ import annotations

import argparse
import dataclasses
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from caevpr.methods import registry
from caevpr.stages import evaluate
from caevpr.stages import features as feature_stage
from caevpr.store import features
from caevpr.config import params
from caevpr.datasets import split


def side_by_side(wide: pd.DataFrame, r1: str = "R@1", ap: str = "AP") -> pd.DataFrame:
    """From columns (metric, path): per metric its fp32 and fast values and their absolute difference."""
    out = pd.DataFrame(index=wide.index)
    for metric, name in (("R@1", r1), ("AP", ap)):
        out[f"{name} fp32"], out[f"{name} fast"] = wide[(metric, "fp32")], wide[(metric, "fast")]
        out[f"{name} |diff|"] = (wide[(metric, "fast")] - wide[(metric, "fp32")]).abs()
    return out


def only_test_pairs(s: split.Split) -> split.Split:
    """The split with only its test pairs and no training images, so that `used` is what they read."""
    regions = {n: np.where(r == "train", split.BUFFER, r) for n, r in s.regions.items()}
    return dataclasses.replace(s, regions=regions, pairs=[p for p in s.pairs if p.region == "test"])


def map_difference(P, root: Path, names: list[str], chunk: int = 64) -> pd.DataFrame:
    """Per backbone, how far each image's fast-path map is from its fp32 map: relative L2 and cosine distance."""
    rows = []
    for bp in P.features.backbones:
        fp32, fast = (features.open_stores(root / label, bp, P.features, names) for label in ("fp32", "fast"))
        rel, cos = [], []
        for name in names:
            for a in range(0, len(fp32[name]), chunk):
                want = np.arange(a, min(a + chunk, len(fp32[name])))
                x = fp32[name].read(want).reshape(len(want), -1).astype(np.float64)
                same = fast[name].rows([fp32[name].images[i] for i in want])
                y = fast[name].read(same).reshape(len(want), -1).astype(np.float64)
                nx, ny = np.linalg.norm(x, axis=1), np.linalg.norm(y, axis=1)
                rel.append(np.linalg.norm(x - y, axis=1) / nx)
                cos.append(1 - (x * y).sum(1) / (nx * ny))
        rel, cos = np.concatenate(rel), np.concatenate(cos)
        rows.append({"backbone": bp.name, "images": len(rel), "relative L2 median": np.median(rel),
                     "relative L2 95%": np.quantile(rel, 0.95), "cosine distance median": np.median(cos)})
    return pd.DataFrame(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--dir", default="/tmp/caevpr-precision", help="scratch folder for the two sets of stores")
    ap.add_argument("--tolerance", type=float, default=0.01)
    args = ap.parse_args()
    P = params.load(args.params)
    needed = [Path("data/split"), Path("data/models"), Path("data/baselines")]
    if not all(p.is_dir() for p in needed):
        print("pipeline outputs missing: running dvc repro train baselines", file=sys.stderr, flush=True)
        subprocess.run(["dvc", "repro", "train", "baselines"], check=True)
    s = only_test_pairs(split.load("data/split"))
    names = list(s.used())
    available, _ = registry.listed(P)
    root = Path(args.dir)
    shutil.rmtree(root, ignore_errors=True)

    scores, built = [], []
    for label, fast in (("fp32", False), ("fast", True)):
        fp = P.features.model_copy(update={"fast": fast})
        started = time.perf_counter()
        table = feature_stage.build(fp, s, root / label)
        built.append(f"{label}: {table['images'].sum()} images, {', '.join(sorted(set(table['precision'])))}, "
                     f"{time.perf_counter() - started:.0f} s")
        Pl = P.model_copy(update={"features": fp})
        ctx, scored = registry.load_context(Pl, available, root / label, "data/baselines", "data/models", names)
        for pair in s.pairs:
            for m in scored:
                r = evaluate.evaluate_method(m, ctx, pair, [1], 1, P.evaluate.histogram_bins)
                scores.append({"pair": pair.name, "method": m.label, "path": label, "queries": pair.n_queries,
                               "R@1": r.recall[1], "AP": r.pr.ap})

    difference = map_difference(P, root, names)
    long = pd.DataFrame(scores)
    out = side_by_side(long.pivot_table(index=["pair", "method"], columns="path", values=["R@1", "AP"], sort=False))
    worst = out[["R@1 |diff|", "AP |diff|"]].max()
    # over all pairs together: R@1 of all their queries, and the mean AP of the pairs
    long["hits"] = long["R@1"] * long["queries"]
    pooled = long.groupby(["method", "path"], sort=False).agg(hits=("hits", "sum"), queries=("queries", "sum"), AP=("AP", "mean"))
    pooled["R@1"] = pooled["hits"] / pooled["queries"]
    over = side_by_side(pooled[["R@1", "AP"]].unstack("path"), "R@1", "mean AP")
    largest = out[["R@1 |diff|", "AP |diff|"]].groupby(level="method", sort=False).max()
    summary = pd.concat([pooled["queries"].unstack("path")["fp32"].rename("queries"), over,
                         largest.rename(columns=lambda c: f"largest {c} of a pair")], axis=1)
    summary = summary[["queries", "R@1 fp32", "R@1 fast", "R@1 |diff|", "largest R@1 |diff| of a pair",
                       "mean AP fp32", "mean AP fast", "mean AP |diff|", "largest AP |diff| of a pair"]]
    backbones = ", ".join(f"{b.name} ({b.weights})" for b in P.features.backbones)
    print(f"# fp32 against fast-path maps, {backbones}, {P.features.height}x{P.features.width}; {'; '.join(built)}")
    print(difference.round(4).to_markdown(index=False))
    print()
    print(out.reset_index().round(4).to_markdown(index=False))
    print("\n# all pairs together: R@1 over all their queries, mean AP over the pairs (one query of a pair of n flips R@1 by 1/n)")
    print(summary.reset_index().round(4).to_markdown(index=False))
    print(f"\nlargest |difference|: R@1 {worst['R@1 |diff|']:.4f}, AP {worst['AP |diff|']:.4f} "
          f"(tolerance {args.tolerance}): {'within' if worst.max() <= args.tolerance else 'NOT within'}")
    shutil.rmtree(root, ignore_errors=True)
    return 0 if worst.max() <= args.tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
