"""Switch the pipeline to a ready configuration, after checking that its datasets and weights are there.

    python -m caevpr.config configs/paper.yaml      # check, then make it params.yaml; then: dvc repro
    python -m caevpr.config --check configs/paper.yaml

Everything missing is listed at once, each with the path where it was looked for, before any work is
done; params.yaml is replaced (atomically) only when nothing is missing.
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from . import params as params_module
from .backbones import weights_problem
from .datasets import expected_paths
from .io import atomic_write

DEMO_ROOT = "data/demo"  # made by the demo stage, so never missing up front


def missing(P) -> list[str]:
    """What a run of params `P` needs and does not find: dataset folders and files, weights, checkpoints."""
    out = []
    for where, d in [("data", P.data)] + [(f"data.test_datasets[{i}]", d) for i, d in enumerate(P.data.test_datasets)]:
        if d.root == DEMO_ROOT:
            continue
        if not Path(d.root).is_dir():
            out.append(f"{where} ({d.kind}): dataset root {d.root} not found")
            continue
        out += [f"{where} ({d.kind}): {p} not found" for p in expected_paths(d)[1:] if not p.exists()]
    for b in P.features.backbones:
        problem = weights_problem(b.name, b.weights)
        if problem:
            out.append(f"features.backbones: {problem}")
    if P.evaluate.netvlad and not Path(P.evaluate.netvlad).is_file():
        out.append(f"evaluate.netvlad: NetVLAD checkpoint {P.evaluate.netvlad} not found (set it to null to report NetVLAD as not available)")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Check a configuration's datasets and weights, then make it params.yaml.")
    ap.add_argument("config", help="a params file, e.g. configs/paper.yaml")
    ap.add_argument("--check", action="store_true", help="only check; leave params.yaml as it is")
    ap.add_argument("--to", default=str(params_module.DEFAULT_PATH), help="the params file to write (default: params.yaml)")
    args = ap.parse_args(argv)
    try:
        P = params_module.load(args.config)
    except params_module.ParamsError as err:
        print(err, file=sys.stderr)
        return 2
    problems = missing(P)
    if problems:
        print(f"{args.config}: {len(problems)} thing(s) missing; nothing was changed:", file=sys.stderr)
        for p in problems:
            print(f"  - {p}", file=sys.stderr)
        print("See docs/datasets.md for where each dataset comes from and how to lay it out.", file=sys.stderr)
        return 1
    if args.check:
        print(f"{args.config}: every dataset and weights file is in place")
        return 0
    with atomic_write(Path(args.to)) as tmp:
        shutil.copyfile(args.config, tmp)
    print(f"{args.config}: every dataset and weights file is in place; copied to {args.to}. Next: dvc repro")
    return 0


if __name__ == "__main__":
    sys.exit(main())
