"""`vpr_bench` (VPR-Bench's layout): `ref/` and `query/` folders and `ground_truth_new.npy`, rows of
`[query_index, [reference indices]]` into the natural file-name order; traversals listed [database, query].
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .images import list_images
from .reader import Reader, Reading
from .traversal import DatasetError, GroundTruth, Traversal

VPR_BENCH_GT = "ground_truth_new.npy"
VPR_BENCH_FOLDERS = ("ref", "query")


def database_and_query(root: Path, specs, default_folders: tuple[str, str], dataset: str) -> list[Traversal]:
    """The two traversals, [database, query], of a dataset whose ground truth indexes its folders' files
    (frames = natural file order); `folder` defaults to the dataset's own folder names."""
    if len(specs) != 2:
        raise DatasetError(f"{root}: {dataset} has two traversals, listed as [database, query]; got {len(specs)}")
    travs = []
    for spec, default in zip(specs, default_folders):
        files = list_images(root / (spec.folder or default), f"{dataset} images in <root>/{default}")
        travs.append(Traversal(name=spec.name, condition=spec.condition, images=tuple(map(str, files)),
                               frames=np.arange(len(files), dtype=np.int64)))
    return travs


def vpr_bench_rows(path: Path) -> list[tuple[int, np.ndarray]]:
    """The rows of a VPR-Bench ground-truth file (`[query_index, [reference indices]]`), as (query index,
    reference indices); an error names the file."""
    try:
        rows = np.load(path, allow_pickle=True)  # an object array: the format VPR-Bench writes
    except Exception as err:
        raise DatasetError(f"{path}: cannot be read as a .npy file ({err})") from None
    out = []
    for row in rows:
        try:
            out.append((int(row[0]), np.atleast_1d(np.asarray(row[1], dtype=np.int64))))
        except (TypeError, ValueError, IndexError):
            raise DatasetError(f"{path}: not VPR-Bench ground truth: rows must be [query_index, [reference indices]], "
                               f"found {row!r}") from None
    return out


def read_vpr_bench(root: Path, specs) -> tuple[list[Traversal], list[GroundTruth]]:
    """The reference and query traversals (frames = file order) and the matrix from ground_truth_new.npy."""
    travs = database_and_query(root, specs, VPR_BENCH_FOLDERS, "VPR-Bench")
    db, q = travs
    path = root / VPR_BENCH_GT
    if not path.is_file():
        raise DatasetError(f"{path}: VPR-Bench ground truth not found")
    matrix = np.zeros((len(q), len(db)), dtype=bool)
    for qi, refs in vpr_bench_rows(path):
        if not 0 <= qi < len(q) or (refs.size and not (0 <= refs.min() and refs.max() < len(db))):
            raise DatasetError(
                f"{path}: row {[qi, refs.tolist()]} indexes outside {len(q)} queries / {len(db)} references "
                f"of {root / (specs[1].folder or 'query')} and {root / (specs[0].folder or 'ref')}"
            )
        matrix[qi, refs] = True
    return travs, [GroundTruth.checked(db, q, matrix, str(path))]


class VPRBenchReader(Reader):
    kind = "vpr_bench"

    def read(self, root, specs):
        travs, gt = read_vpr_bench(root, specs)
        return Reading(travs, ground_truth=gt)

    def expected(self, root, specs):
        return [root / (s.folder or VPR_BENCH_FOLDERS[min(i, 1)]) for i, s in enumerate(specs)] + [root / VPR_BENCH_GT]


READER = VPRBenchReader()
