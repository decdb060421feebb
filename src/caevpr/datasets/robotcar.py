"""Oxford RobotCar in its two layouts.

SDK layout (what the dataset's download gives): `<run>/stereo/centre/<timestamp>.png` and
`<run>/gps/ins.csv`. Images are raw Bayer GBRG mosaics named by their timestamp in microseconds; each
image's position is interpolated from the INS track at its timestamp, and an image outside the INS time
span is an error that names the run.

Authors' layout (the CAE-VPR code): `<run>/pr_dataset.csv` with columns `timestamps, x, y, degree,
dataset_type` (1 = test, 2 = train, 3 = val) and demosaiced images `<run>/stereo/centre/<timestamp>.jpg`.
The csv picks the images (one per metre) and gives each its region, which the split stage then uses.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from .reader import Reader, Reading
from .traversal import DatasetError, Traversal

IMAGE_DIR = Path("stereo") / "centre"
INS_FILE = Path("gps") / "ins.csv"
INS_COLUMNS = [
    "timestamp", "ins_status", "latitude", "longitude", "altitude", "northing", "easting", "down",
    "utm_zone", "velocity_north", "velocity_east", "velocity_down", "roll", "pitch", "yaw",
]
REQUIRED = ("timestamp", "northing", "easting")


def read_ins(path: Path) -> pd.DataFrame:
    """The INS track of a run, sorted by time; errors name the file and the problem."""
    if not path.is_file():
        raise DatasetError(f"{path}: INS file not found (expected <run>/{INS_FILE} of the RobotCar SDK layout)")
    ins = pd.read_csv(path)
    missing = [c for c in REQUIRED if c not in ins.columns]
    if missing:
        raise DatasetError(f"{path}: missing column(s) {missing}; has {list(ins.columns)}")
    if len(ins) < 2:
        raise DatasetError(f"{path}: needs at least two INS rows to interpolate, has {len(ins)}")
    ins = ins.sort_values("timestamp", kind="stable").reset_index(drop=True)
    if ins["timestamp"].duplicated().any():
        dup = ins.loc[ins["timestamp"].duplicated(), "timestamp"].iloc[0]
        raise DatasetError(f"{path}: duplicate INS timestamp {dup}; each row must have its own time")
    return ins


def read_run(root: str | Path, name: str, condition: str, folder: str | None = None) -> Traversal:
    """Read one run of the SDK layout (in `root/folder`, default `root/name`) with interpolated positions."""
    run = Path(root) / (folder or name)
    if not run.is_dir():
        raise DatasetError(f"{run}: RobotCar run folder not found (check data.root and data.traversals)")
    image_dir = run / IMAGE_DIR
    if not image_dir.is_dir():
        raise DatasetError(f"{image_dir}: image folder not found (expected <run>/{IMAGE_DIR}/<timestamp>.png)")
    files = sorted(p for p in os.listdir(image_dir) if not p.startswith("."))
    stamps, images = [], []
    for f in files:
        stem, ext = os.path.splitext(f)
        if ext.lower() != ".png" or not stem.isdigit():
            raise DatasetError(f"{image_dir / f}: not a <timestamp>.png image; remove it from the image folder")
        stamps.append(int(stem))
        images.append(str(image_dir / f))
    if not images:
        raise DatasetError(f"{image_dir}: traversal {name!r} has no images")
    ts = np.asarray(stamps, dtype=np.int64)
    order = np.argsort(ts, kind="stable")
    ts, images = ts[order], [images[i] for i in order]
    if np.any(np.diff(ts) == 0):
        raise DatasetError(f"{image_dir}: duplicate image timestamps")

    ins = read_ins(run / INS_FILE)
    t0, t1 = int(ins["timestamp"].iloc[0]), int(ins["timestamp"].iloc[-1])
    outside = (ts < t0) | (ts > t1)
    if outside.any():
        raise DatasetError(
            f"run {name!r}: {int(outside.sum())} of {len(ts)} images lie outside the INS time span "
            f"{t0}..{t1} of {run / INS_FILE} (first outside: {ts[outside][0]}); the GPS must cover every image"
        )
    t = ins["timestamp"].to_numpy(np.int64)
    east = np.interp(ts, t, ins["easting"].to_numpy(float))
    north = np.interp(ts, t, ins["northing"].to_numpy(float))
    return Traversal(
        name=name,
        condition=condition,
        images=tuple(images),
        positions=np.column_stack([east, north]),
        timestamps=ts,
        image_format="bayer_gbrg",
    )


AUTHORS_CSV = "pr_dataset.csv"
AUTHORS_REGIONS = {1: "test", 2: "train", 3: "val"}  # dataset_type in the authors' pr_dataset.csv


def read_authors_run(root: str | Path, name: str, condition: str, folder: str | None = None) -> tuple[Traversal, np.ndarray]:
    """Read one run of the authors' layout: the traversal, and the region label of each of its images."""
    run = Path(root) / (folder or name)
    csv = run / AUTHORS_CSV
    if not csv.is_file():
        raise DatasetError(f"{csv}: not found (the authors' layout has <run>/{AUTHORS_CSV}; "
                           "for the SDK layout set data.kind: robotcar_sdk)")
    table = pd.read_csv(csv, skipinitialspace=True)
    table.columns = [c.strip() for c in table.columns]
    missing = [c for c in ("timestamps", "x", "y", "dataset_type") if c not in table.columns]
    if missing:
        raise DatasetError(f"{csv}: missing column(s) {missing}; has {list(table.columns)}")
    if table.empty:
        raise DatasetError(f"{csv}: no rows; traversal {name!r} has no images")
    if table["timestamps"].duplicated().any():
        dup = table.loc[table["timestamps"].duplicated(), "timestamps"].iloc[0]
        raise DatasetError(f"{csv}: duplicate timestamp {dup}; each row must name its own image")
    bad = sorted(set(table["dataset_type"]) - set(AUTHORS_REGIONS))
    if bad:
        raise DatasetError(f"{csv}: dataset_type values {bad} are not 1 (test), 2 (train) or 3 (val)")
    images = [run / IMAGE_DIR / f"{int(t)}.jpg" for t in table["timestamps"]]
    absent = [p for p in images if not p.is_file()]
    if absent:
        raise DatasetError(
            f"{csv}: {len(absent)} of {len(images)} rows have no image (first: {absent[0]}); the csv and "
            f"<run>/{IMAGE_DIR}/<timestamp>.jpg must match"
        )
    trav = Traversal(
        name=name,
        condition=condition,
        images=tuple(str(p) for p in images),
        positions=table[["x", "y"]].to_numpy(float),
        timestamps=table["timestamps"].to_numpy(np.int64),
    )
    return trav, table["dataset_type"].map(AUTHORS_REGIONS).to_numpy(object)


def write_ins(path: Path, timestamps: np.ndarray, easting: np.ndarray, northing: np.ndarray, utm_zone: str = "30U") -> None:
    """Write an INS track in the SDK's column layout (the fields this project does not use are plausible fillers)."""
    n = len(timestamps)
    heading = np.unwrap(np.arctan2(np.gradient(easting), np.gradient(northing)))
    dt = np.gradient(np.asarray(timestamps, float)) * 1e-6
    frame = pd.DataFrame(
        {
            "timestamp": np.asarray(timestamps, np.int64),
            "ins_status": ["INS_SOLUTION_GOOD"] * n,
            "latitude": 51.75 + (np.asarray(northing) - northing[0]) / 111_320.0,
            "longitude": -1.25 + (np.asarray(easting) - easting[0]) / 69_000.0,
            "altitude": np.full(n, 60.0),
            "northing": northing,
            "easting": easting,
            "down": np.full(n, -60.0),
            "utm_zone": [utm_zone] * n,
            "velocity_north": np.gradient(northing) / dt,
            "velocity_east": np.gradient(easting) / dt,
            "velocity_down": np.zeros(n),
            "roll": np.zeros(n),
            "pitch": np.zeros(n),
            "yaw": heading,
        },
        columns=INS_COLUMNS,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(path, index=False, float_format="%.6f")


class SDKReader(Reader):
    """The RobotCar SDK's layout: <run>/stereo/centre/<timestamp>.png (Bayer GBRG) and <run>/gps/ins.csv."""

    kind = "robotcar_sdk"

    def read(self, root, specs):
        return Reading([read_run(root, s.name, s.condition, s.folder) for s in specs])

    def expected(self, root, specs):
        return [p for s in specs for p in (root / (s.folder or s.name) / IMAGE_DIR, root / (s.folder or s.name) / INS_FILE)]


class AuthorsReader(Reader):
    """The authors' layout: <run>/<AUTHORS_CSV> with each image's region, beside the SDK's image folder."""

    kind = "robotcar_authors"

    def read(self, root, specs):
        runs = [read_authors_run(root, s.name, s.condition, s.folder) for s in specs]
        return Reading([t for t, _ in runs], regions={t.name: r for t, r in runs})

    def expected(self, root, specs):
        return [p for s in specs for p in (root / (s.folder or s.name) / AUTHORS_CSV, root / (s.folder or s.name) / IMAGE_DIR)]


SDK = SDKReader()
AUTHORS = AuthorsReader()
