"""Nordland: seasons of one train journey, matched by frame number, in the layouts people have.

- Season folders of frame-numbered images (`summer/images-00010.png`, `winter/00010.png`, ...): the frame is
  the last number in the file name. Numbers are divided by their common step, so a copy that keeps every
  10th frame (`../shared/data/nordland_trimmed`) counts frames of that copy.
- VPR-datasets-downloader (`images/test/database`, `images/test/queries`, names `@0@<north>@@@@@<n>@...`):
  the frame is the `<n>` field (or the dummy northing divided by the tool's 25/10.5 m frame spacing).
- The authors' code: `Reference/`, `Live/` and `GroundTruth.csv`, whose rows give each Live image its
  Reference image (by file name or 0-based index); a Live image takes its Reference image's frame.
Correct matches are then the database frames within `split.frame_window` of the query's frame.
"""
from __future__ import annotations

import math
import re
from functools import reduce
from pathlib import Path

import numpy as np
import pandas as pd

from .images import list_images
from .reader import Reader, Reading
from .traversal import DatasetError, Traversal

GROUND_TRUTH = "GroundTruth.csv"
DOWNLOADER_FRAME_M = 25 / 10.5  # VPR-datasets-downloader's dummy metres between consecutive frames
LAYOUT = "frame-numbered images such as images-00010.png, or @utm@ names of VPR-datasets-downloader"


def frame_number(path: Path) -> int:
    """The frame number a file name carries (see the module docstring); an error names a file without one."""
    if path.name.startswith("@"):
        fields = path.stem.split("@")
        if len(fields) > 7 and fields[7].isdigit():
            return int(fields[7])
        try:
            return round(float(fields[2]) / DOWNLOADER_FRAME_M)
        except (IndexError, ValueError):
            raise DatasetError(f"{path}: an @-name without a frame field or northing (VPR-datasets-downloader layout expected)") from None
    digits = re.findall(r"\d+", path.stem)
    if not digits:
        raise DatasetError(f"{path}: no frame number in the file name (expected {LAYOUT})")
    return int(digits[-1])


def _ground_truth_frames(csv: Path, live: list[Path], reference: list[Path], ref_frames: np.ndarray) -> np.ndarray:
    """Frame of each Live image: that of the Reference image its GroundTruth.csv row names."""
    table = pd.read_csv(csv, dtype=str, skipinitialspace=True)
    if table.shape[1] < 2:
        raise DatasetError(f"{csv}: needs two columns (Live image, Reference image), has {list(table.columns)}")
    cols = {c.strip().lower(): c for c in table.columns}
    q_col = next((cols[k] for k in ("live", "query", "queries") if k in cols), table.columns[0])
    r_col = next((cols[k] for k in ("reference", "ref", "database") if k in cols), table.columns[1])

    def lookup(values: pd.Series, files: list[Path], what: str) -> np.ndarray:
        by_name = {p.name: i for i, p in enumerate(files)} | {p.stem: i for i, p in enumerate(files)}
        out = []
        for v in values.str.strip():
            if v in by_name:
                out.append(by_name[v])
            elif v.isdigit() and int(v) < len(files):
                out.append(int(v))
            else:
                raise DatasetError(f"{csv}: {what} entry {v!r} is neither a file of that folder nor an index below {len(files)}")
        return np.asarray(out, dtype=np.int64)

    rows_q = lookup(table[q_col], live, "Live")
    rows_r = lookup(table[r_col], reference, "Reference")
    if len(set(rows_q)) != len(rows_q):
        raise DatasetError(f"{csv}: a Live image appears in more than one row")
    missing = np.setdiff1d(np.arange(len(live)), rows_q)
    if len(missing):
        raise DatasetError(
            f"{csv}: missing rows for {len(missing)} of {len(live)} Live images (first: {live[missing[0]].name}); "
            f"every Live image needs its Reference image"
        )
    frames = np.empty(len(live), dtype=np.int64)
    frames[rows_q] = ref_frames[rows_r]
    return frames


def read(root: Path, specs) -> list[Traversal]:
    """Every listed season (`folder`, default its name, under `root`) as a frame-indexed traversal."""
    files = {s.name: list_images(root / (s.folder or s.name), LAYOUT) for s in specs}
    csv = root / GROUND_TRUTH
    by_folder = {Path(s.folder or s.name).name.lower(): s.name for s in specs}
    live = by_folder.get("live") if csv.is_file() else None
    numbers = {name: np.asarray([frame_number(p) for p in fs], dtype=np.int64)
               for name, fs in files.items() if name != live}
    folder_of = {s.name: root / (s.folder or s.name) for s in specs}
    for name, n in numbers.items():
        ordered = np.sort(n)
        repeats = ordered[1:][np.diff(ordered) == 0]
        if len(repeats):
            raise DatasetError(f"{folder_of[name]}: two images carry frame number {repeats[0]}; each frame must appear once")
    union = np.unique(np.concatenate(list(numbers.values())))
    step = reduce(math.gcd, np.diff(union).tolist(), 0) or 1
    frames = {name: (n - union[0]) // step for name, n in numbers.items()}
    if live is not None:
        ref = by_folder.get("reference")
        if ref is None:
            raise DatasetError(f"{csv}: a Live folder with GroundTruth.csv needs a traversal whose folder is Reference")
        frames[live] = _ground_truth_frames(csv, files[live], files[ref], frames[ref])
    return [
        Traversal(name=s.name, condition=s.condition, images=tuple(str(p) for p in files[s.name]), frames=frames[s.name])
        for s in specs
    ]


class NordlandReader(Reader):
    kind = "nordland"

    def read(self, root, specs):
        return Reading(read(root, specs))


READER = NordlandReader()
