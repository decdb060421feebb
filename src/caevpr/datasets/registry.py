"""Open the datasets that `params.yaml` names (`data` section) as traversals, as they are distributed; the readers
(one module each, a `reader.Reader`) are listed here, one import line each: a new layout is a module and a line.

One entry point for every stage, so the readers, the root check and the unreadable-image policy are the
same everywhere. `data` is the dataset that is split into train/val/test regions; `data.test_datasets`
are evaluation-only datasets (the paper trains on RobotCar and also tests on Nordland and UACampus),
every image of which is a test image. Datasets are only ever read.
"""
from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..run.progress import progress
from .images import UnreadableImageError, check_readable
from .reader import Dataset, Reader, Reading
from .traversal import DatasetError, Traversal

# the readers, one line each (data.kind -> reader; each module's docstring describes its layout)
from .robotcar import SDK as robotcar_sdk  # noqa: F401
from .robotcar import AUTHORS as robotcar_authors  # noqa: F401
from .nordland import READER as nordland  # noqa: F401
from .uacampus import READER as uacampus  # noqa: F401
from .gardens_point import READER as gardens_point  # noqa: F401
from .utm_folders import READER as utm_folders  # noqa: F401
from .vpr_bench import READER as vpr_bench  # noqa: F401

READERS = {r.kind: r for r in list(globals().values()) if isinstance(r, Reader)}  # the lines above, in their order


def reader_of(params, where: str = "data") -> Reader:
    """The reader of a dataset's params (`data` or an entry of `data.test_datasets`, named by `where`)."""
    if params.kind not in READERS:
        raise DatasetError(f"{where}.kind={params.kind!r} in params.yaml is not a dataset layout this package reads; "
                           f"choose one of {', '.join(READERS)} (docs/datasets.md)")
    return READERS[params.kind]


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
    reading = reader_of(params, where).read(root, params.traversals)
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


def expected_paths(params, where: str = "data") -> list[Path]:
    """The dataset's root, then the folders and files its reader needs there (`Reader.expected`), without reading."""
    root = Path(params.root)
    return [root, *reader_of(params, where).expected(root, params.traversals)]
