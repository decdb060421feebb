"""Open the datasets that `params.yaml` names (`data` section) as traversals, as they are distributed.

One entry point for every stage, so the readers, the root check and the unreadable-image policy are the
same everywhere. `data` is the dataset that is split into train/val/test regions; `data.test_datasets`
are evaluation-only datasets (the paper trains on RobotCar and also tests on Nordland and UACampus),
every image of which is a test image. Datasets are only ever read.
"""
from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..run.progress import progress
from . import gardens_point, nordland, robotcar, uacampus, utm_folders, vpr_bench
from .images import UnreadableImageError, check_readable
from .traversal import DatasetError, GroundTruth, Traversal


@dataclass
class Reading:
    """What a reader returns: the traversals, and where the dataset gives them, regions or a ground-truth matrix."""

    traversals: list[Traversal]
    regions: dict[str, np.ndarray] | None = None  # traversal -> region per image (the authors' RobotCar csv)
    ground_truth: list[GroundTruth] = field(default_factory=list)


def _robotcar_sdk(root: Path, specs) -> Reading:
    return Reading([robotcar.read_run(root, s.name, s.condition, s.folder) for s in specs])


def _robotcar_authors(root: Path, specs) -> Reading:
    runs = [robotcar.read_authors_run(root, s.name, s.condition, s.folder) for s in specs]
    return Reading([t for t, _ in runs], regions={t.name: r for t, r in runs})


def _nordland(root: Path, specs) -> Reading:
    return Reading(nordland.read(root, specs))


def _uacampus(root: Path, specs) -> Reading:
    travs, gt = uacampus.read(root, specs)
    return Reading(travs, ground_truth=gt)


def _gardens_point(root: Path, specs) -> Reading:
    return Reading(gardens_point.read(root, specs))


def _utm_folders(root: Path, specs) -> Reading:
    return Reading(utm_folders.read_utm(root, specs))


def _vpr_bench(root: Path, specs) -> Reading:
    travs, gt = vpr_bench.read_vpr_bench(root, specs)
    return Reading(travs, ground_truth=gt)


# data.kind -> reader; each module's docstring describes its layout
READERS = {
    "robotcar_sdk": _robotcar_sdk,
    "robotcar_authors": _robotcar_authors,
    "nordland": _nordland,
    "uacampus": _uacampus,
    "gardens_point": _gardens_point,
    "utm_folders": _utm_folders,
    "vpr_bench": _vpr_bench,
}


@dataclass
class Dataset:
    """Every traversal the stages use, with what the datasets say about regions and ground truth."""

    traversals: list[Traversal]
    skipped: dict[str, str] = field(default_factory=dict)  # image path -> reason it was skipped as unreadable
    regions: dict[str, np.ndarray] | None = None  # given by the split dataset (authors' RobotCar), else computed
    ground_truth: list[GroundTruth] = field(default_factory=list)
    test_only: set[str] = field(default_factory=set)  # traversals of evaluation-only datasets
    environment: dict[str, str] = field(default_factory=dict)  # traversal -> environment (Table 1)


def _unreadable(trav: Traversal, skip: bool, skipped: dict) -> np.ndarray:
    """Indices of the images of `trav` to keep; an unreadable one stops unless `skip`."""
    bad = []
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:  # OpenCV decodes without the GIL
        reasons = list(progress(pool.map(check_readable, trav.images), total=len(trav), desc=f"checking {trav.name}", leave=False))
    for i, (path, reason) in enumerate(zip(trav.images, reasons)):
        if reason is None:
            continue
        if not skip:
            raise UnreadableImageError(
                f"{path}: unreadable image ({reason}); replace the file, or set data.skip_unreadable: true "
                f"to skip and count such images"
            )
        bad.append(i)
        skipped[path] = reason
    keep = np.setdiff1d(np.arange(len(trav)), bad)
    if len(keep) == 0:
        raise DatasetError(f"traversal {trav.name!r}: every image is unreadable")
    return keep


def read_one(params, check_images: bool, skip_unreadable: bool, skipped: dict, where: str) -> Reading:
    """Read one dataset (`data` or an entry of `data.test_datasets`, named by `where` in messages)."""
    root = Path(params.root)
    if not root.is_dir():
        raise DatasetError(
            f"dataset root {root} ({where}.root in params.yaml) does not exist; set it to the folder that holds "
            f"the traversals" + (", or run the demo stage to generate the default one" if where == "data" else "")
        )
    reading = READERS[params.kind](root, params.traversals)
    if params.degrade is not None:
        d = params.degrade.degradation()
        reading = dataclasses.replace(reading, traversals=[dataclasses.replace(t, degrade=d) for t in reading.traversals])
    if not check_images:
        return reading
    travs, regions = [], {} if reading.regions is not None else None
    for trav in reading.traversals:
        keep = _unreadable(trav, skip_unreadable, skipped)
        travs.append(trav if len(keep) == len(trav) else trav.subset(keep))
        if regions is not None:
            regions[trav.name] = reading.regions[trav.name][keep]
    return Reading(travs, regions, reading.ground_truth)


def open_dataset(data, check_images: bool = True) -> Dataset:
    """Read the `data` params' dataset and its test datasets; check each image is intact unless told not to."""
    skipped: dict[str, str] = {}
    main = read_one(data, check_images, data.skip_unreadable, skipped, "data")
    ds = Dataset(traversals=list(main.traversals), skipped=skipped, regions=main.regions,
                 ground_truth=list(main.ground_truth),
                 environment={t.name: data.environment for t in main.traversals})
    for i, extra in enumerate(data.test_datasets):
        r = read_one(extra, check_images, data.skip_unreadable, skipped, f"data.test_datasets[{i}]")
        ds.traversals += r.traversals
        ds.ground_truth += r.ground_truth
        ds.test_only |= {t.name for t in r.traversals}
        ds.environment |= {t.name: extra.environment for t in r.traversals}
    return ds


def expected_paths(params) -> list[Path]:
    """The folders and files a reader of `params` (`data` or a test dataset) needs, without reading them."""
    root, kind = Path(params.root), params.kind
    out = [root]
    for i, s in enumerate(params.traversals):
        if kind == "robotcar_sdk":
            run = root / (s.folder or s.name)
            out += [run / robotcar.IMAGE_DIR, run / robotcar.INS_FILE]
        elif kind == "robotcar_authors":
            run = root / (s.folder or s.name)
            out += [run / robotcar.AUTHORS_CSV, run / robotcar.IMAGE_DIR]
        elif kind == "uacampus":
            out.append(root / (s.folder or uacampus.FOLDERS[min(i, 1)]))
        elif kind == "vpr_bench":
            out.append(root / (s.folder or vpr_bench.VPR_BENCH_FOLDERS[min(i, 1)]))
        else:
            out.append(root / (s.folder or s.name))
    out += {"uacampus": [root / uacampus.GT_FILE], "vpr_bench": [root / vpr_bench.VPR_BENCH_GT]}.get(kind, [])
    return out
