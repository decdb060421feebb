"""What every stage pays before its own work: `python -m caevpr.run.notebook` on a notebook whose only cells
are the parameters and a stage's set-up cell (notebook.setup() and that stage's imports), timed end to end
(the runner's imports, the kernel, the set-up cell, the rendered HTML, the provenance record), this checkout
against a baseline commit, alternating round by round so that a busy machine slows both alike; the median of
the rounds is shown.

The baseline runs with its own src/ (`git archive`) and, where its pins differ from this checkout's, its own
versions of the packages named by --baseline-packages (installed with `pip install --target` into a temporary
folder ahead of this environment on PYTHONPATH): a commit's pins are part of what its stages cost.
Usage: python bench/runner.py [--baseline d6a4662] [--baseline-packages "jsonschema==4.26.0 rfc3987-syntax==1.1.0"]
       [--stage 03_train] [--rounds 5]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nbformat

from limits import machine
from startup import first_imports, src_of

ROOT = Path(__file__).resolve().parents[1]


def stage_folder(stage: str, rev: str | None) -> Path:
    """A folder with a dvc.yaml (notebook.setup() looks for one) and the one-cell stage notebook."""
    folder = Path(tempfile.mkdtemp(prefix=f"runner-{rev or 'here'}-"))
    (folder / "dvc.yaml").write_text("stages: {}\n")
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "caevpr", "display_name": "caevpr", "language": "python"}})
    nb.cells = [nbformat.v4.new_code_cell("x = 1", metadata={"tags": ["parameters"]}),
                nbformat.v4.new_code_cell("from caevpr.run import notebook\nnotebook.setup()\n" + first_imports(stage, rev))]
    nbformat.write(nb, folder / "stage.ipynb")
    return folder


def packages(specs: str) -> Path | None:
    """The baseline's own versions of some packages, in a folder to put ahead on PYTHONPATH."""
    if not specs:
        return None
    target = Path(tempfile.mkdtemp(prefix="runner-packages-"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), *specs.split()],
                   check=True, capture_output=True)
    return target


def seconds(folder: Path, path: list[Path]) -> float:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(map(str, path))}
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "caevpr.run.notebook", "stage.ipynb"], cwd=folder, env=env, check=True,
                   capture_output=True)
    return time.perf_counter() - started


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="d6a4662", help="commit whose src/ is the baseline")
    ap.add_argument("--baseline-packages", default="jsonschema==4.26.0 rfc3987-syntax==1.1.0",
                    help="the baseline's pins that differ from this checkout's ('' for none)")
    ap.add_argument("--stage", default="03_train", help="the stage notebook whose set-up cell is run")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    extra = packages(args.baseline_packages)
    sides = {f"baseline ({args.baseline})": (stage_folder(args.stage, args.baseline), [src_of(args.baseline), *([extra] if extra else [])]),
             "this checkout": (stage_folder(args.stage, None), [ROOT / "src"])}
    times = {label: [] for label in sides}
    for _ in range(args.rounds):
        for label, (folder, path) in sides.items():
            times[label].append(seconds(folder, path))
    base, here = (statistics.median(t) for t in times.values())
    print(f"# one stage's fixed cost ({args.stage}'s set-up cell), {machine()}; median of {args.rounds} rounds")
    print("| side | seconds |\n|---|---|")
    for label, t in times.items():
        print(f"| {label} | {statistics.median(t):.2f} |")
    print(f"| this checkout / baseline | {here / base:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
