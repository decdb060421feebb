"""Nearest-neighbour search speed: 7,500 database x 1,000 query descriptors at 4096-d, top 20.

`search.top_k` (chunked torch matrix products with a running top-k, what the evaluation uses) against
the naive baseline in the same process: the full query x database similarity matrix in NumPy, then a sort
of each row. Both give the same neighbours (checked). Usage: python bench/search.py [--db 7500] [--q 1000] [--dim 4096]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import pandas as pd
import torch

from caevpr.retrieval import search


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", type=int, default=7500)
    ap.add_argument("--q", type=int, default=1000)
    ap.add_argument("--dim", type=int, default=4096)
    ap.add_argument("--k", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    db = search.InMemory(rng.standard_normal((args.db, args.dim), dtype=np.float32))
    q = search.InMemory(rng.standard_normal((args.q, args.dim), dtype=np.float32))

    def naive():
        sim = q.values @ db.values.T
        return np.argsort(-sim, axis=1, kind="stable")[:, :args.k]

    def chunked():
        return search.top_k(q, db, args.k).index

    rows = []
    for label, fn in (("naive: full matrix + argsort (NumPy)", naive), ("search.top_k (chunked, torch)", chunked)):
        fn()  # warm-up
        seconds = min(_timed(fn) for _ in range(args.repeat))
        rows.append({"method": label, "seconds": seconds})
    assert (naive() == chunked()).mean() > 0.999  # the same neighbours (ties aside)
    table = pd.DataFrame(rows)
    table["speed-up"] = table["seconds"].iloc[0] / table["seconds"]
    print(f"# {args.db} database x {args.q} queries, {args.dim}-d, top {args.k}; best of {args.repeat}; "
          f"{torch.get_num_threads()} threads, torch {torch.__version__}")
    print(table.round(3).to_markdown(index=False))
    return 0


def _timed(fn) -> float:
    started = time.perf_counter()
    fn()
    return time.perf_counter() - started


if __name__ == "__main__":
    sys.exit(main())
