"""The data model: a traversal of a route, and an evaluation pair with its ground truth.

A `Traversal` is one drive (or one season of a train journey): its images in order, with positions in
metres and timestamps where known, or frame indices for datasets known only by frame. An `EvalPair`
says which database traversal each query traversal is matched against, and which database images are
correct for each query: within a radius in metres, within a frame window, or from an explicit matrix.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

IMAGE_FORMATS = ("rgb", "bayer_gbrg")


@dataclass(frozen=True)
class Degradation:
    """What a traversal's images are turned into before the backbone sees them (`degrade:` of a dataset in
    params.yaml): grayscale or not, then downscaled to width x height, as the Nordland copy here is (64x32,
    three equal channels); the features stage then resizes them to its input as it does every image. It makes
    a full-frame dataset comparable with the thumbnails, and it is part of the feature store's identity."""

    width: int
    height: int
    grayscale: bool = True

    @property
    def label(self) -> str:
        """`grayscale 64x32` (or `colour 64x32`): in split.csv, the store's index and captions."""
        return f"{'grayscale' if self.grayscale else 'colour'} {self.width}x{self.height}"

    @classmethod
    def of_label(cls, label: str) -> "Degradation":
        colour, size = label.split(" ")
        width, height = size.split("x")
        return cls(int(width), int(height), colour == "grayscale")


class DatasetError(ValueError):
    """A dataset on disk is missing, empty or inconsistent: the message names the file or folder."""


@dataclass(frozen=True, eq=False)
class Traversal:
    """One traversal: image paths in capture order plus where (and when) each was taken."""

    name: str
    condition: str
    images: tuple[str, ...]
    positions: np.ndarray | None = None  # (N, 2) easting, northing in metres
    timestamps: np.ndarray | None = None  # (N,) int64 microseconds
    frames: np.ndarray | None = None  # (N,) int64 frame index
    image_format: str = "rgb"
    degrade: Degradation | None = None  # applied to every image as it is read (images.degraded)

    def __post_init__(self):
        n = len(self.images)
        if n == 0:
            raise DatasetError(f"traversal {self.name!r} has no images")
        if self.image_format not in IMAGE_FORMATS:
            raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {self.image_format!r}")
        if self.positions is None and self.frames is None:
            raise ValueError(f"traversal {self.name!r} needs positions or frame indices")
        for attr, shape in (("positions", (n, 2)), ("timestamps", (n,)), ("frames", (n,))):
            value = getattr(self, attr)
            if value is not None and np.shape(value) != shape:
                raise DatasetError(
                    f"traversal {self.name!r}: {attr} has shape {np.shape(value)}, expected {shape} "
                    f"(one per image)"
                )

    def __len__(self) -> int:
        return len(self.images)

    def subset(self, index) -> "Traversal":
        """The traversal restricted to `index` (an integer array or boolean mask), order kept."""
        index = np.asarray(index)
        if index.dtype == bool:
            index = np.flatnonzero(index)

        def pick(a):
            return None if a is None else np.asarray(a)[index]

        return Traversal(
            name=self.name,
            condition=self.condition,
            images=tuple(self.images[i] for i in index),
            positions=pick(self.positions),
            timestamps=pick(self.timestamps),
            frames=pick(self.frames),
            image_format=self.image_format,
            degrade=self.degrade,
        )

    def distance_travelled(self) -> np.ndarray:
        """Cumulative distance in metres along the traversal (0 at its first image)."""
        if self.positions is None:
            raise ValueError(f"traversal {self.name!r} has no positions")
        steps = np.linalg.norm(np.diff(self.positions, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])


@dataclass(frozen=True, eq=False)
class EvalPair:
    """Queries of one traversal matched against a whole database traversal.

    `positives[i]` holds the sorted database indices that are correct for query i; queries with none
    were dropped at construction and are counted in `dropped`.
    """

    name: str
    database: Traversal
    query: Traversal
    positives: tuple[np.ndarray, ...]
    region: str = "test"
    dropped: int = 0
    criterion: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if len(self.positives) != len(self.query):
            raise ValueError(f"pair {self.name!r}: {len(self.positives)} positive lists for {len(self.query)} queries")

    @property
    def n_queries(self) -> int:
        return len(self.query)

    def positive_matrix(self) -> np.ndarray:
        """Dense (queries x database) boolean ground truth."""
        gt = np.zeros((len(self.query), len(self.database)), dtype=bool)
        for i, p in enumerate(self.positives):
            gt[i, p] = True
        return gt

    @classmethod
    def _build(cls, name, database, query, positives, **kw) -> "EvalPair":
        keep = np.array([len(p) > 0 for p in positives], dtype=bool)
        return cls(
            name=name,
            database=database,
            query=query.subset(keep),
            positives=tuple(np.sort(np.asarray(p, dtype=np.int64)) for p, k in zip(positives, keep) if k),
            dropped=int((~keep).sum()),
            **kw,
        )

    @classmethod
    def from_radius(cls, name, database: Traversal, query: Traversal, radius_m: float = 25.0, **kw) -> "EvalPair":
        """Correct = database images within `radius_m` metres of the query (the paper: 25 m)."""
        if database.positions is None or query.positions is None:
            raise ValueError(f"pair {name!r}: a radius needs positions on both traversals")
        from sklearn.neighbors import NearestNeighbors  # here: scikit-learn takes a second or two to import

        nn = NearestNeighbors(radius=radius_m).fit(database.positions)
        positives = nn.radius_neighbors(query.positions, return_distance=False)
        return cls._build(name, database, query, list(positives), criterion=f"within {radius_m:g} m", **kw)

    @classmethod
    def from_frame_window(cls, name, database: Traversal, query: Traversal, window: int | tuple[int, int] = 2, **kw) -> "EvalPair":
        """Correct = database frames f with lo <= f - query_frame <= hi (an int w means -w..w)."""
        if database.frames is None or query.frames is None:
            raise ValueError(f"pair {name!r}: a frame window needs frame indices on both traversals")
        lo, hi = (-window, window) if np.isscalar(window) else window
        order = np.argsort(database.frames, kind="stable")
        sorted_frames = database.frames[order]
        left = np.searchsorted(sorted_frames, query.frames + lo, side="left")
        right = np.searchsorted(sorted_frames, query.frames + hi, side="right")
        positives = [order[a:b] for a, b in zip(left, right)]
        return cls._build(name, database, query, positives, criterion=f"frames {lo:+d}..{hi:+d}", **kw)

    @classmethod
    def from_matrix(cls, name, database: Traversal, query: Traversal, matrix, **kw) -> "EvalPair":
        """Correct = nonzero entries of an explicit (queries x database) matrix (e.g. UACampus gt.mat)."""
        matrix = np.asarray(matrix)
        if matrix.shape != (len(query), len(database)):
            raise DatasetError(
                f"pair {name!r}: ground-truth matrix has shape {matrix.shape}, expected "
                f"({len(query)} queries, {len(database)} database images)"
            )
        positives = [np.flatnonzero(row) for row in matrix]
        return cls._build(name, database, query, positives, criterion="ground-truth matrix", **kw)


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """An explicit ground-truth matrix between a database and a query traversal, read from `source`.

    Kept with the image lists it indexes, so that it still applies after images are dropped (unreadable)
    or queries are restricted to a region: `restricted` looks rows and columns up by image path."""

    database: Traversal
    query: Traversal
    matrix: np.ndarray  # (queries, database) bool
    source: str

    @classmethod
    def checked(cls, database: Traversal, query: Traversal, matrix, source: str) -> "GroundTruth":
        """Check the matrix has one row per query and one column per database image (transposed if stored so)."""
        matrix = np.asarray(matrix, dtype=bool)
        want = (len(query), len(database))
        if matrix.shape != want and matrix.T.shape == want:
            matrix = matrix.T
        if matrix.shape != want:
            raise DatasetError(
                f"{source}: ground-truth matrix has shape {matrix.shape}, expected {want} "
                f"({len(query)} images in the query folder, {len(database)} in the database folder)"
            )
        return cls(database=database, query=query, matrix=matrix, source=source)

    def restricted(self, database: Traversal, query: Traversal) -> np.ndarray:
        """The (query x database) sub-matrix for traversals whose images are among this matrix's."""
        rows = {p: i for i, p in enumerate(self.query.images)}
        cols = {p: i for i, p in enumerate(self.database.images)}
        return self.matrix[np.ix_([rows[p] for p in query.images], [cols[p] for p in database.images])]
