"""What the split stage's image check costs: `images.check_readable` (a full decode by the readers' own
decoder) on RobotCar-sized images, against PIL's header-only `verify()` (the check it replaced, which let a
JPEG cut short through) as the baseline in the same run, and the time for a paper-sized dataset.

Images: scikit-image's photos resized to RobotCar's 1280x960, written as the SDK's Bayer GBRG PNGs and as
the authors' RGB JPEGs (quality 95), 64 of each. Threads: `registry.open_dataset` checks on every core.

    python bench/check.py                # 64 images per format, 200,000 images for the paper's estimate
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from PIL import Image
from skimage import data as photos

from caevpr.datasets.images import check_readable, mosaic_gbrg


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else the architecture."""
    try:
        return next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.machine()


def pil_verify(path) -> str | None:
    try:
        with Image.open(path) as im:
            im.verify()
    except Exception as err:
        return str(err)
    return None


def rate(fn, paths, threads: int, rounds: int = 3) -> float:
    """Best images/s of `rounds` passes of `fn` over `paths` on `threads` threads."""
    best = 0.0
    for _ in range(rounds):
        started = time.perf_counter()
        with ThreadPoolExecutor(max_workers=threads) as pool:
            assert not any(pool.map(fn, paths))
        best = max(best, len(paths) / (time.perf_counter() - started))
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=64)
    ap.add_argument("--paper", type=int, default=200_000, help="images of the paper-sized estimate")
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    print(f"machine: {cpu_model()}, {cores} cores; OpenCV {cv2.__version__}")
    sources = [photos.astronaut(), photos.chelsea(), photos.coffee(), photos.rocket()]
    base = Path(tempfile.mkdtemp(prefix="check_"))
    try:
        files = {"Bayer PNG (SDK)": [], "RGB JPEG (authors)": []}
        for i in range(args.images):
            rgb = cv2.resize(sources[i % len(sources)], (1280, 960), interpolation=cv2.INTER_CUBIC)
            rgb = np.roll(rgb, 17 * i, axis=1)  # not the same bytes every time
            png, jpg = base / f"{i}.png", base / f"{i}.jpg"
            cv2.imwrite(str(png), mosaic_gbrg(rgb))
            cv2.imwrite(str(jpg), rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
            files["Bayer PNG (SDK)"].append(png)
            files["RGB JPEG (authors)"].append(jpg)
        rows = []
        for fmt, paths in files.items():
            mb = sum(p.stat().st_size for p in paths) / len(paths) / 2**20
            old = rate(pil_verify, paths, cores)
            for threads in sorted({1, cores}):
                new = rate(check_readable, paths, threads)
                rows.append({"format": fmt, "MB per image": round(mb, 2), "threads": threads,
                             "check_readable img/s": round(new, 1), "PIL verify img/s (baseline)": round(old, 1),
                             "ratio to baseline": round(new / old, 3),
                             f"minutes for {args.paper:,} images": round(args.paper / new / 60, 1)})
        print(pd.DataFrame(rows).to_markdown(index=False))
    finally:
        shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
