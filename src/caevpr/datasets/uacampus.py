"""UACampus: `database/images/` (night), `query/images/` (day) and `gt.mat`, a 0/1 matrix of which
database images are correct for each query (647 x 647; rows are queries, columns database images, both
in natural file-name order). Traversals are listed as [database, query]."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.io

from .reader import Reader, Reading
from .traversal import DatasetError, GroundTruth, Traversal
from .vpr_bench import database_and_query

GT_FILE = "gt.mat"
FOLDERS = ("database/images", "query/images")


def read_matrix(path: Path) -> np.ndarray:
    """The one 2-D numeric variable of a .mat file, as booleans; errors name the file."""
    if not path.is_file():
        raise DatasetError(f"{path}: ground-truth file not found (UACampus ships it as <root>/{GT_FILE})")
    try:
        content = scipy.io.loadmat(path)
    except Exception as err:  # scipy raises several types for truncated, HDF5 (v7.3) or foreign files
        raise DatasetError(f"{path}: cannot be read as a MATLAB (v5) file ({err}); re-save it with save(..., '-v7')") from None
    arrays = {k: v for k, v in content.items() if not k.startswith("__") and isinstance(v, np.ndarray) and v.ndim == 2}
    if len(arrays) != 1:
        raise DatasetError(f"{path}: expected one 2-D ground-truth matrix, found variables {sorted(arrays)}")
    return np.asarray(next(iter(arrays.values())) != 0)


def read(root: Path, specs) -> tuple[list[Traversal], list[GroundTruth]]:
    """The database and query traversals (frames = file order) and their ground-truth matrix."""
    travs = database_and_query(root, specs, FOLDERS, "UACampus")
    db, q = travs
    matrix = read_matrix(root / GT_FILE)
    return travs, [GroundTruth.checked(db, q, matrix, str(root / GT_FILE))]


class UACampusReader(Reader):
    kind = "uacampus"

    def read(self, root, specs):
        travs, gt = read(root, specs)
        return Reading(travs, ground_truth=gt)

    def expected(self, root, specs):
        return [root / (s.folder or FOLDERS[min(i, 1)]) for i, s in enumerate(specs)] + [root / GT_FILE]


READER = UACampusReader()
