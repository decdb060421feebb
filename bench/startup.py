"""Stage notebook start-up: seconds to import what each stage notebook's first cell imports, this checkout's
src/ against a baseline commit's, in fresh interpreters.

Each stage's caevpr import lines are taken from its notebook at each side's commit (the module paths changed
with the subpackages) and run with `python -c` on the baseline's src/ (`git archive`, in a temporary folder)
and on this checkout's, alternating round by round so
that a busy machine slows both alike; the median of the rounds is shown. The kernel start itself (papermill,
ipykernel) is the same for both and not timed.
Usage: python bench/startup.py [--baseline 82b3df5] [--rounds 5]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import pandas as pd

from limits import machine

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("01_split", "02_features", "03_train", "04_baselines", "05_evaluate", "06_report")


def first_imports(stage: str, rev: str | None = None) -> str:
    """The caevpr import lines of the stage notebook's set-up cell (the cell that calls notebook.setup()), as this
    checkout has it or, with `rev`, as that commit had it."""
    path = f"notebooks/{stage}.ipynb"
    text = (ROOT / path).read_text() if rev is None else subprocess.run(
        ["git", "show", f"{rev}:{path}"], cwd=ROOT, check=True, capture_output=True, text=True).stdout
    cells = json.loads(text)["cells"]
    setup = next("".join(c["source"]) for c in cells if c["cell_type"] == "code" and "notebook.setup()" in "".join(c["source"]))
    return "\n".join(line for line in setup.splitlines() if re.match(r"(from|import) ", line))


def src_of(rev: str) -> Path:
    """The baseline's src/ folder, unpacked into a temporary folder."""
    archive = subprocess.run(["git", "archive", rev, "src"], cwd=ROOT, check=True, capture_output=True).stdout
    folder = Path(tempfile.mkdtemp(prefix=f"startup-{rev}-"))
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    return folder / "src"


def seconds(src: Path, code: str) -> float:
    """Wall seconds of a fresh interpreter that runs `code` with caevpr from `src`."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    started = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True, capture_output=True)
    return time.perf_counter() - started


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="82b3df5", help="commit whose src/ is the baseline")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    sources = {f"baseline ({args.baseline})": src_of(args.baseline), "this checkout": ROOT / "src"}
    revs = dict(zip(sources, (args.baseline, None)))
    times = {(stage, label): [] for stage in STAGES for label in sources}
    empty = {label: [] for label in sources}  # the interpreter alone, for reference
    for _ in range(args.rounds):
        for label, src in sources.items():
            empty[label].append(seconds(src, "pass"))
            for stage in STAGES:
                times[stage, label].append(seconds(src, first_imports(stage, revs[label])))
    base, here = sources
    rows = [{"stage notebook": stage, f"{base} s": statistics.median(times[stage, base]),
             "this checkout s": statistics.median(times[stage, here]),
             "time vs baseline": statistics.median(times[stage, here]) / statistics.median(times[stage, base])}
            for stage in STAGES]
    rows.append({"stage notebook": "all six", f"{base} s": sum(r[f"{base} s"] for r in rows),
                 "this checkout s": sum(r["this checkout s"] for r in rows)})
    rows[-1]["time vs baseline"] = rows[-1]["this checkout s"] / rows[-1][f"{base} s"]
    print(f"{machine()}; median of {args.rounds} rounds; an empty interpreter takes {statistics.median(empty[here]):.2f} s")
    print(pd.DataFrame(rows).to_markdown(index=False, floatfmt=".2f"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
