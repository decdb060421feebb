"""Dataset splitting: geographically non-overlapping train / val / test regions and evaluation pairs.

Regions are laid along the route of a reference traversal by distance travelled (shares from params)
and given to every image of every traversal by its nearest reference point, so all traversals agree.
Then every validation image within `buffer_m` of a test image, and every training image within
`buffer_m` of a validation or test image, becomes "buffer" (used by nobody). Datasets known only by
frame index are split by frame ranges with a gap instead. Evaluation pairs follow the paper: queries
from the val/test region of the query traversal, database = the whole database traversal.
"""
from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
import cv2
import numpy as np
import pandas as pd

from ..run.atomic import atomic_write
from ..run.progress import progress
from .images import read_image
from .reader import Dataset
from .traversal import Degradation, EvalPair, Traversal


REGIONS = ("train", "val", "test")
EVAL_REGIONS = ("val", "test")
BUFFER = "buffer"


@dataclass(frozen=True, eq=False)
class Split:
    """The outcome of the split stage: kept traversals, each image's region, and the evaluation pairs."""

    traversals: dict[str, Traversal]
    regions: dict[str, np.ndarray]  # traversal name -> region label per image
    pairs: list[EvalPair]
    how: str = ""  # how the regions were made (shown by the split notebook; not saved)

    def pair(self, database: str, query: str, region: str = "test") -> EvalPair:
        """The pair of split.pairs (`database` as configured: `summer`, or `summer@region`) and region."""
        for p in self.pairs:
            if p.name == f"{database}__{query}" and p.region == region:
                return p
        raise KeyError(f"no {region} pair with database {database!r} and query {query!r}")

    def validation_pair(self, database: str, query: str) -> EvalPair | None:
        """The validation pair of a configured pair (its query traversal's validation region against the same
        database); None for a pair of an evaluation-only dataset, whose rivals are chosen on the training
        dataset's first validation pair (pair_results.validation_sources)."""
        return next((p for p in self.pairs if (p.name, p.region) == (f"{database}__{query}", "val")), None)

    def training_validation_pairs(self) -> list[EvalPair]:
        """The validation pairs the training reports (Recall@1/5 every few epochs, averaged): each configured pair's
        validation pair, but of a query traversal matched both ways only the one against the whole database, as the
        training has always validated (the paper's protocol, `@region`, is scored by the evaluation), so that
        adding the paper's protocol to a configuration changes no training history."""
        val = [p for p in self.pairs if p.region == "val"]
        whole = {p.query.name for p in val if len(p.database) == len(self.traversals[p.database.name])}
        return [p for p in val if p.query.name not in whole or len(p.database) == len(self.traversals[p.database.name])]

    def in_region(self, name: str, region: str) -> Traversal:
        """The images of traversal `name` that lie in `region` (e.g. the training images)."""
        return self.traversals[name].subset(self.regions[name] == region)

    def used(self) -> dict[str, Traversal]:
        """Per traversal, the images a later stage reads: training and validation images (the CAE's training
        set and validation loss, of every traversal, also one in no pair), whole database traversals and the
        queries of every pair (buffer images of traversals that are only queried are left out)."""
        out = {}
        for name, trav in self.traversals.items():
            keep = np.isin(self.regions[name], ("train", "val"))
            for p in self.pairs:
                if p.database.name == name:
                    keep[:] = True
                elif p.query.name == name:
                    keep |= np.isin(np.asarray(trav.images), p.query.images)
            if keep.any():
                out[name] = trav.subset(keep)
        return out


def subsample(trav: Traversal, sampling_m: float) -> Traversal:
    """Keep one image per `sampling_m` metres travelled (the paper: one per metre)."""
    if trav.positions is None:
        return trav
    keep, last = [0], trav.positions[0]
    for i in range(1, len(trav)):
        if np.linalg.norm(trav.positions[i] - last) >= sampling_m:
            keep.append(i)
            last = trav.positions[i]
    return trav.subset(np.asarray(keep))


def _neighbours(**kwargs):
    """scikit-learn's NearestNeighbors, imported here: only the split stage draws regions, and every stage
    imports this module (to load the split) without needing it."""
    from sklearn.neighbors import NearestNeighbors

    return NearestNeighbors(**kwargs)


def _nearest_distance(points: np.ndarray, to: np.ndarray) -> np.ndarray:
    if len(to) == 0:
        return np.full(len(points), np.inf)
    dist, _ = _neighbours(n_neighbors=1).fit(to).kneighbors(points)
    return dist[:, 0]


def _apply_buffer(points: np.ndarray, labels: np.ndarray, buffer_m: float) -> np.ndarray:
    """Turn val images near test images, and train images near val/test images, into buffer."""
    labels = labels.copy()
    if buffer_m <= 0:
        return labels
    val = labels == "val"
    near_test = _nearest_distance(points[val], points[labels == "test"]) < buffer_m
    labels[np.flatnonzero(val)[near_test]] = BUFFER
    train = labels == "train"
    near_eval = _nearest_distance(points[train], points[np.isin(labels, EVAL_REGIONS)]) < buffer_m
    labels[np.flatnonzero(train)[near_eval]] = BUFFER
    return labels


def _share_edges(shares, total: float) -> np.ndarray:
    fractions = np.array([shares.train, shares.val, shares.test])
    return np.concatenate([[0.0], np.cumsum(fractions)]) * total


def _route_labels(reference: Traversal, shares, revisit_m: float) -> np.ndarray:
    """Label the reference route by *new* distance travelled: a stretch that drives again past an earlier
    place (within `revisit_m`, not just the previous metres) adds no length and takes that place's label,
    so a route that crosses or repeats itself does not put one street into two regions."""
    s = reference.distance_travelled()
    step = np.diff(s, prepend=0.0)
    nbrs = _neighbours(radius=max(revisit_m, 1e-6)).fit(reference.positions).radius_neighbors(
        reference.positions, return_distance=False)
    earlier = np.full(len(s), -1)
    for i, js in enumerate(nbrs):
        back = js[(js < i) & (s[i] - s[js] > 3 * revisit_m)]
        if len(back):
            earlier[i] = back.min()
    novel = np.cumsum(np.where(earlier < 0, step, 0.0))
    edges = _share_edges(shares, novel[-1])
    labels = np.asarray(REGIONS, dtype=object)[np.clip(np.searchsorted(edges, novel, side="right") - 1, 0, 2)]
    for i in np.flatnonzero(earlier >= 0):
        labels[i] = labels[earlier[i]]
    return labels


def assign_regions_by_position(traversals: list[Traversal], reference: Traversal, shares, buffer_m: float) -> dict[str, np.ndarray]:
    """Regions for every image of every traversal, laid along the reference route by distance travelled."""
    ref_labels = _route_labels(reference, shares, max(buffer_m, 1.0))
    nn = _neighbours(n_neighbors=1).fit(reference.positions)
    points = np.concatenate([t.positions for t in traversals])
    nearest = nn.kneighbors(points, return_distance=False)[:, 0]
    labels = _apply_buffer(points, ref_labels[nearest].astype(object), buffer_m)
    bounds = np.cumsum([0] + [len(t) for t in traversals])
    return {t.name: labels[a:b] for t, a, b in zip(traversals, bounds[:-1], bounds[1:])}


def assign_regions_by_frame(traversals: list[Traversal], shares, gap: int) -> dict[str, np.ndarray]:
    """Regions by frame ranges with `gap` frames left out (as buffer) before each new region."""
    frames = np.concatenate([t.frames for t in traversals])
    lo, hi = int(frames.min()), int(frames.max()) + 1
    edges = lo + _share_edges(shares, hi - lo)
    out = {}
    for t in traversals:
        idx = np.clip(np.searchsorted(edges, t.frames, side="right") - 1, 0, 2)
        labels = np.asarray(REGIONS, dtype=object)[idx]
        start_of_region = edges[idx]
        labels[(idx > 0) & (t.frames < start_of_region + gap)] = BUFFER
        out[t.name] = labels
    return out


def pair_label(database: Traversal, query: Traversal) -> str:
    """The paper's naming, e.g. 'dbNight vs. qSnow'."""
    def camel(s: str) -> str:
        return "".join(w.capitalize() for w in s.replace("/", " ").replace("_", " ").replace("-", " ").split())

    return f"db{camel(database.condition)} vs. q{camel(query.condition)}"


def _ground_truth_for(ground_truth, database: str, query: str):
    """The explicit matrix for (database, query), None when the pair has none; reversed use is an error."""
    for g in ground_truth:
        if (g.database.name, g.query.name) == (database, query):
            return g
        if (g.database.name, g.query.name) == (query, database):
            raise ValueError(
                f"pair {database}__{query}: {g.source} gives the ground truth the other way round (database "
                f"{g.database.name!r}, queries {g.query.name!r}); swap database and query in split.pairs"
            )
    return None


def mean_grey(trav: Traversal) -> np.ndarray:
    """The mean grey level (0-255, OpenCV's luma) of each image as the backbone would see it (degraded if it is)."""
    def one(path):
        return float(cv2.cvtColor(read_image(path, trav.image_format, trav.degrade), cv2.COLOR_RGB2GRAY).mean())

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:  # OpenCV decodes without the GIL
        return np.array(list(progress(pool.map(one, trav.images), total=len(trav), desc=f"grey level of {trav.name}", leave=False)))


def lit_images(trav: Traversal, dark_below: float) -> np.ndarray:
    """Which images of `trav` a `@lit` pair keeps: those whose mean grey level is at least `dark_below` (Nordland's
    tunnel frames are near-black; the usual Nordland partitions drop them)."""
    return mean_grey(trav) >= dark_below


def make_pairs(traversals: dict[str, Traversal], regions: dict[str, np.ndarray], pairs, radius_m: float,
               frame_window, ground_truth=(), test_only=frozenset(), environment=None, dark_below: float = 20.0) -> list[EvalPair]:
    """For each configured (database, query): a val and a test pair, queries from that region (test only for
    evaluation-only datasets); the database is the whole traversal, or with `database: <name>@region` only its
    images of the same region (the paper's Nordland protocol); with `query: <name>@lit` the images darker than
    `dark_below` are left out of both (`lit_images`). Correct matches: an explicit matrix where the dataset has
    one, else within `radius_m` metres where both traversals have positions, else within `frame_window` frames."""
    out = []
    environment = environment or {}
    for p in pairs:
        whole, q = traversals[p.database_traversal], traversals[p.query_traversal]
        gt = _ground_truth_for(ground_truth, whole.name, q.name)
        lit = {t.name: lit_images(t, dark_below) for t in (whole, q)} if p.lit else None
        for region in ("test",) if q.name in test_only else EVAL_REGIONS:
            name = p.name
            keep = regions[whole.name] == region if p.database != whole.name else np.ones(len(whole), dtype=bool)
            if lit:
                keep &= lit[whole.name]
            db = whole if keep.all() else whole.subset(keep)
            in_region = regions[q.name] == region
            if lit:
                in_region &= lit[q.name]
            if not in_region.any():
                raise ValueError(
                    f"pair {name}: traversal {q.name!r} has no images left in the {region} region; "
                    f"lower split.buffer_m or raise split.shares.{region}"
                )
            queries = q.subset(in_region)
            same_region = p.database != whole.name
            dark = f", frames darker than {dark_below:g} left out" if lit else ""
            meta = {"label": pair_label(db, q) + (" (same region)" if same_region else "") + (" (lit frames)" if lit else ""),
                    "environment": environment.get(q.name, ""),
                    "database images": (f"the {region} region only (the paper's Nordland protocol)" if same_region
                                        else "whole traversal") + dark}
            if gt is not None:
                out.append(EvalPair.from_matrix(name, db, queries, gt.restricted(db, queries), region=region, meta=meta))
            elif db.positions is not None and q.positions is not None:
                out.append(EvalPair.from_radius(name, db, queries, radius_m, region=region, meta=meta))
            else:
                out.append(EvalPair.from_frame_window(name, db, queries, frame_window, region=region, meta=meta))
    return out


def split_dataset(dataset: Dataset, sp) -> Split:
    """Run the whole split from `split` params on a `registry.Dataset`.

    The split dataset is subsampled and cut into regions (by position, or by frame), unless it gives its
    own regions (the authors' RobotCar csv): then those are used as they are. Evaluation-only traversals
    are kept whole, every image a test image. Then the evaluation pairs are built."""
    test_only = dataset.test_only
    main = [t for t in dataset.traversals if t.name not in test_only]
    if dataset.regions is not None:
        kept, regions, how = main, {t.name: np.asarray(dataset.regions[t.name], dtype=object) for t in main}, "given by the dataset"
    else:
        kept = [subsample(t, sp.sampling_m) for t in main]
        by_name = {t.name: t for t in kept}
        if all(t.positions is not None for t in kept):
            reference = by_name[sp.reference] if sp.reference else kept[0]
            regions, how = assign_regions_by_position(kept, reference, sp.shares, sp.buffer_m), "by position along the route"
        elif all(t.frames is not None for t in kept):
            regions, how = assign_regions_by_frame(kept, sp.shares, sp.frame_gap), "by frame ranges"
        else:
            raise ValueError("every traversal needs positions, or every traversal frame indices, to be split")
    extra = [t for t in dataset.traversals if t.name in test_only]
    regions |= {t.name: np.full(len(t), "test", dtype=object) for t in extra}
    by_name = {t.name: t for t in kept + extra}
    pairs = make_pairs(by_name, regions, sp.pairs, sp.radius_m, sp.frame_window,
                       dataset.ground_truth, test_only, dataset.environment, sp.dark_below)
    return Split(traversals=by_name, regions=regions, pairs=pairs, how=how)


# ---------------------------------------------------------------- summaries

def min_distance_between(split: Split, a: str | tuple[str, ...], b: str | tuple[str, ...]) -> float:
    """Smallest distance in metres between any image in region(s) `a` and any in region(s) `b`, all traversals."""
    a, b = np.atleast_1d(a), np.atleast_1d(b)
    placed = {n: t for n, t in split.traversals.items() if t.positions is not None}
    pa = np.concatenate([t.positions[np.isin(split.regions[n], a)] for n, t in placed.items()])
    pb = np.concatenate([t.positions[np.isin(split.regions[n], b)] for n, t in placed.items()])
    return float(_nearest_distance(pa, pb).min()) if len(pa) and len(pb) else float("inf")


def separation(split: Split, buffer_m: float) -> pd.Series:
    """Smallest train-to-val/test and val-to-test distances (metres) beside the buffer they must respect.

    Over the traversals with positions; empty when the split dataset is frame-indexed (its regions are
    separated by frame gaps instead)."""
    if not any(t.positions is not None and (split.regions[n] == "train").any() for n, t in split.traversals.items()):
        return pd.Series(dtype=float)
    return pd.Series({
        "train to val/test (m)": min_distance_between(split, "train", ("val", "test")),
        "val to test (m)": min_distance_between(split, "val", "test"),
        "buffer_m": buffer_m,
    })


def region_counts(split: Split) -> pd.DataFrame:
    """Images per traversal and region, with each region's share of the traversal."""
    rows = []
    for name, labels in split.regions.items():
        row = {"traversal": name, "condition": split.traversals[name].condition, "images": len(labels)}
        for r in (*REGIONS, BUFFER):
            row[r] = int((labels == r).sum())
        rows.append(row)
    df = pd.DataFrame(rows).set_index("traversal")
    for r in (*REGIONS, BUFFER):
        df[f"{r}_share"] = (df[r] / df["images"]).round(3)
    return df


def same_place(split: Split, used: dict[str, Traversal]) -> dict[str, int]:
    """For a figure of one place under every condition: per traversal of `used`, the index of one image.

    Traversals linked by evaluation pairs form one dataset, and each dataset shows one place: the middle
    query of its first test pair. A traversal with positions takes its image nearest to that query; the
    pair's own traversals otherwise take the query itself and its first correct database match (by frame
    window or ground-truth matrix); any other frame-indexed traversal its nearest frame. A traversal in
    no pair (one that only trains) is placed by position against the first placed pair, else its middle."""
    test = [p for p in split.pairs if p.region == "test"]
    group = {n: n for n in split.traversals}

    def root(n):
        while group[n] != n:
            n = group[n]
        return n

    for p in test:
        group[root(p.query.name)] = root(p.database.name)
    first = {}
    for p in test:
        first.setdefault(root(p.database.name), p)
    placed = next((p for p in test if p.query.positions is not None), None)
    out = {}
    for name, trav in used.items():
        p = first.get(root(name))
        if p is None and placed is not None and trav.positions is not None:
            p = placed
        if p is None:
            out[name] = len(trav) // 2
            continue
        i = p.n_queries // 2
        row = {img: k for k, img in enumerate(trav.images)}
        if trav.positions is not None and p.query.positions is not None:
            out[name] = int(np.argmin(np.linalg.norm(trav.positions - p.query.positions[i], axis=1)))
        elif name == p.query.name:
            out[name] = row.get(p.query.images[i], len(trav) // 2)
        elif name == p.database.name:
            out[name] = row.get(p.database.images[p.positives[i][0]], len(trav) // 2)
        elif trav.frames is not None and p.query.frames is not None:
            out[name] = int(np.argmin(np.abs(trav.frames - p.query.frames[i])))
        else:
            out[name] = len(trav) // 2
    return out


def table1(split: Split, environment: str) -> pd.DataFrame:
    """The paper's Table 1: per evaluation pair, environment, reference and query counts and conditions."""
    rows = []
    for p in split.pairs:
        rows.append(
            {
                "Dataset": p.meta.get("label", p.name),
                "Queries from": p.region,
                "Environment": p.meta.get("environment") or environment,
                "Reference": f"{len(p.database)} ({p.database.condition})",
                "Reference images": p.meta.get("database images", "whole traversal"),
                "Query": f"{p.n_queries} ({p.query.condition})",
                "Correct if": p.criterion,
                "Queries dropped (no positive)": p.dropped,
            }
        )
    return pd.DataFrame(rows)


# ---------------------------------------------------------------- persistence

SPLIT_CSV = "split.csv"
PAIRS_JSON = "pairs.json"


def save(split: Split, folder: str | Path) -> None:
    """Write split.csv (every kept image with its region) and pairs.json (pair definitions), atomically."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    frames = []
    for name, t in split.traversals.items():
        n = len(t)
        frames.append(
            pd.DataFrame(
                {
                    "traversal": name,
                    "condition": t.condition,
                    "image": t.images,
                    "image_format": t.image_format,
                    "degrade": t.degrade.label if t.degrade else "",
                    "timestamp": t.timestamps if t.timestamps is not None else pd.array([pd.NA] * n, dtype="Int64"),
                    "easting": t.positions[:, 0] if t.positions is not None else np.nan,
                    "northing": t.positions[:, 1] if t.positions is not None else np.nan,
                    "frame": t.frames if t.frames is not None else pd.array([pd.NA] * n, dtype="Int64"),
                    "region": split.regions[name],
                }
            )
        )
    table = pd.concat(frames, ignore_index=True)
    if not (table["degrade"] != "").any():
        table = table.drop(columns="degrade")  # a split without degraded images is written as before the option
    with atomic_write(folder / SPLIT_CSV) as tmp:
        table.to_csv(tmp, index=False, float_format="%.3f")
    row_of = {name: {img: i for i, img in enumerate(t.images)} for name, t in split.traversals.items()}
    pairs = [
        {
            "name": p.name,
            "label": p.meta.get("label", p.name),
            "environment": p.meta.get("environment", ""),
            "region": p.region,
            "database": p.database.name,
            "database images": p.meta.get("database images", "whole traversal"),
            "database_rows": None if len(p.database) == len(split.traversals[p.database.name]) else
            [row_of[p.database.name][img] for img in p.database.images],
            "query": p.query.name,
            "criterion": p.criterion,
            "dropped": p.dropped,
            "query_rows": [row_of[p.query.name][img] for img in p.query.images],
            "positives": [pos.tolist() for pos in p.positives],
        }
        for p in split.pairs
    ]
    with atomic_write(folder / PAIRS_JSON) as tmp:
        Path(tmp).write_text(json.dumps(pairs, indent=1))


def _degradation(rows: pd.DataFrame) -> Degradation | None:
    """A traversal's `degrade` from split.csv (no column: a split saved before the option existed)."""
    label = rows["degrade"].iloc[0] if "degrade" in rows else ""
    return Degradation.of_label(label) if isinstance(label, str) and label else None


def load(folder: str | Path) -> Split:
    """Read back what `save` wrote."""
    folder = Path(folder)
    table = pd.read_csv(folder / SPLIT_CSV, dtype={"traversal": str, "image": str})
    traversals, regions = {}, {}
    for name, rows in table.groupby("traversal", sort=False):
        has_pos = rows["easting"].notna().all()
        has_frames = rows["frame"].notna().all()
        traversals[name] = Traversal(
            name=name,
            condition=str(rows["condition"].iloc[0]),
            images=tuple(rows["image"]),
            positions=rows[["easting", "northing"]].to_numpy(float) if has_pos else None,
            timestamps=rows["timestamp"].to_numpy(np.int64) if rows["timestamp"].notna().all() else None,
            frames=rows["frame"].to_numpy(np.int64) if has_frames else None,
            image_format=str(rows["image_format"].iloc[0]),
            degrade=_degradation(rows),
        )
        regions[name] = rows["region"].to_numpy(object)
    pairs = []
    for d in json.loads((folder / PAIRS_JSON).read_text()):
        q = traversals[d["query"]].subset(np.asarray(d["query_rows"], dtype=np.int64))
        db = traversals[d["database"]]
        if d.get("database_rows") is not None:
            db = db.subset(np.asarray(d["database_rows"], dtype=np.int64))
        pairs.append(
            EvalPair(
                name=d["name"],
                database=db,
                query=q,
                positives=tuple(np.asarray(p, dtype=np.int64) for p in d["positives"]),
                region=d["region"],
                dropped=d["dropped"],
                criterion=d["criterion"],
                meta={"label": d["label"], "environment": d.get("environment", ""),
                      "database images": d.get("database images", "whole traversal")},
            )
        )
    return Split(traversals=traversals, regions=regions, pairs=pairs)
