"""Gardens Point Walking: a campus walked three times, `day_left/`, `day_right/` and `night_right/`, each
`Image000.jpg` ... `Image199.jpg`; the same index is the same place in every traversal. Read by frame (the
index), so a match is correct within `split.frame_window` frames: with 2, exactly VPR-Bench's ground truth
for it (`ground_truth_vprbench.npy`, clipped to the 200 places; tests/test_readers.py compares them)."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .images import list_images
from .reader import Reader, Reading
from .traversal import DatasetError, Traversal

FOLDERS = ("day_left", "day_right", "night_right")
LAYOUT = "Gardens Point Walking images Image000.jpg ... Image199.jpg"
NAME = re.compile(r"Image(\d+)\.\w+", re.IGNORECASE)


def place(path: Path) -> int:
    """The place index in an `ImageNNN.jpg` name; an error names a file without one."""
    m = NAME.fullmatch(path.name)
    if not m:
        raise DatasetError(f"{path}: not named ImageNNN.jpg ({LAYOUT}); the number is the place index")
    return int(m[1])


def read(root: Path, specs) -> list[Traversal]:
    """Every listed traversal (`folder`, default its name: day_left, day_right, night_right) by place index."""
    travs = []
    for s in specs:
        files = list_images(root / (s.folder or s.name), LAYOUT)
        travs.append(Traversal(name=s.name, condition=s.condition, images=tuple(map(str, files)),
                               frames=np.asarray([place(p) for p in files], dtype=np.int64)))
    return travs


class GardensPointReader(Reader):
    kind = "gardens_point"

    def read(self, root, specs):
        return Reading(read(root, specs))


READER = GardensPointReader()
