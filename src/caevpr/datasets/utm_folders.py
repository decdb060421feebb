"""`utm_folders` (VPR-datasets-downloader, VPR-methods-evaluation): image folders whose file names are
`@<utm_east>@<utm_north>@...`; a database image is correct within `split.radius_m` metres."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .images import list_images
from .reader import Reader, Reading
from .traversal import DatasetError, Traversal

UTM_LAYOUT = "images named @<utm_east>@<utm_north>@...@.jpg"


def utm_position(path: Path) -> tuple[float, float]:
    """(east, north) in metres from an `@east@north@...` file name; an error names a file without them."""
    fields = path.name.split("@")
    try:
        if fields[0] != "":
            raise ValueError
        return float(fields[1]), float(fields[2])
    except (IndexError, ValueError):
        raise DatasetError(f"{path}: file name does not carry @<utm_east>@<utm_north>@ (expected {UTM_LAYOUT})") from None


def read_utm(root: Path, specs) -> list[Traversal]:
    """Every listed folder as a traversal with UTM positions."""
    travs = []
    for s in specs:
        files = list_images(root / (s.folder or s.name), UTM_LAYOUT)
        positions = np.asarray([utm_position(p) for p in files], dtype=float)
        travs.append(Traversal(name=s.name, condition=s.condition, images=tuple(map(str, files)), positions=positions))
    return travs


class UTMFoldersReader(Reader):
    kind = "utm_folders"

    def read(self, root, specs):
        return Reading(read_utm(root, specs))


READER = UTMFoldersReader()
