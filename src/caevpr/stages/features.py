"""The features stage: every store the split and params.yaml ask for, computed (or reused when complete) and
the rest of the feature folder pruned; `python -m caevpr.stages.features --part i/n` computes one share of
every store, one per GPU, before `dvc repro` completes them."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import pandas as pd

from ..store.extract import extract_traversal
from ..store.features import MAPS, prune, store_dir, store_names


def build(features_params, split, root: str | Path, part: tuple[int, int] | None = None) -> "pd.DataFrame":
    """The features stage: for every configured backbone, a store per traversal of the images the split
    uses (`Split.used`); anything else under `root` is removed. Returns one row per store: what it holds and how
    long this run took for it (about 0 s when a complete store was reused). With `part` = (i, n), only that share
    of every store is computed (see `extract`) and nothing is published or removed. The colour-jittered copies a
    recipe with jitter trains on are the train stage's (train.deferred_jitter), made only while it has epochs left."""
    from ..models.backbones import load_backbone

    fp, rows, keep = features_params, [], []
    used = split.used()
    for bp in fp.backbones:
        backbone = load_backbone(bp.name, bp.weights, bp.preprocess)
        for name in store_names(split):
            path = store_dir(root, bp, fp) / name
            started = time.perf_counter()
            store = extract_traversal(backbone, bp, fp, used[name], path, name, part=part)
            seconds = time.perf_counter() - started
            if store is None:
                continue
            keep.append(path)
            rows.append({
                "backbone": bp.name, "weights": store.index["weights"], "store": name, "images": len(store),
                "map (C, H, W)": "x".join(map(str, store.shape[1:])), "precision": store.index["precision"],
                "compiled": store.index.get("compiled", False),
                "MB": round((path / MAPS).stat().st_size / 2**20, 1), "seconds": round(seconds, 1),
                "images/s": round(len(store) / seconds, 2) if seconds > 1 else None,
            })
    removed = prune(root, keep) if part is None else []
    if removed:
        print("removed stores of other configurations:", *removed, sep="\n  ")
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    """`python -m caevpr.stages.features --part i/n`: compute the i-th of n shares of every store the features stage
    makes, e.g. one per GPU (CUDA_VISIBLE_DEVICES=i); then `dvc repro` completes and publishes the stores."""
    from ..datasets import split
    from ..config import params

    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--part", required=True, help="i/n, 0 <= i < n")
    ap.add_argument("--split", default="data/split")
    ap.add_argument("--out", default="data/features")
    args = ap.parse_args(argv)
    try:
        i, n = (int(x) for x in args.part.split("/"))
        if not 0 <= i < n:
            raise ValueError
    except ValueError:
        ap.error(f"--part {args.part!r}: expected i/n with 0 <= i < n, e.g. 0/2")
    P = params.load(args.params)
    print(build(P.features, split.load(args.split), args.out, part=(i, n)).to_string())
    return 0


if __name__ == "__main__":
    sys.exit(main())
