"""The paper miniature timed end to end: configs/paper.yaml shrunk as tests/test_paper_config.py shrinks it
(every dataset layout, VGG16 and AlexNet, c1 and c2, NetVLAD, the six pairs), run by `dvc repro` in a
temporary copy of the repository, on the device `features.device` and `train.device` pick (`auto`: CUDA where
one is visible, so bench/gpu.sh runs the whole CUDA path). Nordland's 40 frames per season are linked from
../shared/data where it is beside the repository, else written as random frames of their size (speed does not
depend on them). Prints the device and each stage's seconds (papermill's durations of the rendered notebooks).
Usage: python bench/miniature.py [--keep DIR]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(Path(__file__).parent)]
from conftest import SHARED_DATA, copy_repo, dvc  # noqa: E402
from limits import machine  # noqa: E402
from stages import by_stage, stage_seconds  # noqa: E402
from test_paper_config import _miniature, make_world  # noqa: E402 (the test's miniature, not a copy of it)

def run(work: Path) -> None:
    """Build the miniature's datasets and repository copy under `work`, run it, print the figures."""
    nordland = SHARED_DATA / "nordland_trimmed"
    world = make_world(work / "datasets", nordland if nordland.is_dir() else None)
    repo = work / "repo"
    repo.mkdir()
    copy_repo(repo, _miniature(world), "configs/paper.yaml")
    started = time.perf_counter()
    dvc(repo, "repro", "report")  # every stage but the demo town, which this configuration does not read
    total = time.perf_counter() - started
    seconds = stage_seconds(repo / "reports")
    device = (f"{torch.cuda.get_device_name(0)}, host " if torch.cuda.is_available() else "CPU ") + machine()
    print(f"# paper miniature (tests/test_paper_config.py), dvc repro on {device}; Nordland frames: "
          f"{'real' if nordland.is_dir() else 'random stand-ins'}")
    print(by_stage(seconds).to_markdown())
    print(f"\ndvc repro, wall: {total:.0f} s (stage notebooks: {seconds['seconds'].sum():.0f} s)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", help="build the miniature in this new folder and keep it (default: a temporary one)")
    args = ap.parse_args()
    if args.keep:
        Path(args.keep).mkdir(parents=True)
        run(Path(args.keep))
    else:
        with tempfile.TemporaryDirectory(prefix="caevpr-miniature-") as work:
            run(Path(work))
    return 0


if __name__ == "__main__":
    sys.exit(main())
