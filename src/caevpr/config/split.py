"""params.yaml's `split` section: the non-overlapping regions and the evaluation pairs (datasets/split.py)."""
from __future__ import annotations

from pydantic import Field, field_validator, model_validator

from .section import Section


class Shares(Section):
    train: float = Field(gt=0.0, lt=1.0)
    val: float = Field(gt=0.0, lt=1.0)
    test: float = Field(gt=0.0, lt=1.0)

    @model_validator(mode="after")
    def _sum_to_one(self):
        total = self.train + self.val + self.test
        if abs(total - 1.0) > 1e-6:
            raise ValueError(f"train + val + test must be 1, got {total:g}")
        return self


class PairParams(Section):
    """One evaluation pair. `database: summer` matches the queries against the whole summer traversal
    (RobotCar's protocol); `database: summer@region` against its frames of the query's own region only (the
    paper's Nordland: 1415 reference frames against 1415 queries of the same stretch). `query: winter@lit` drops
    the dark frames (mean grey level below split.dark_below: Nordland's tunnels) from the queries and the
    database alike."""

    database: str = Field(min_length=1)
    query: str = Field(min_length=1)

    @property
    def database_traversal(self) -> str:
        return self.database.removesuffix(REGION_DATABASE)

    @property
    def query_traversal(self) -> str:
        return self.query.removesuffix(LIT_QUERY)

    @property
    def lit(self) -> bool:
        """Whether the pair leaves dark frames out (`query: <name>@lit`)."""
        return self.query.endswith(LIT_QUERY)

    @property
    def name(self) -> str:
        """The pair's name: its folder under reports/eval/, its key in report.paper_datasets."""
        return f"{self.database}__{self.query}"


REGION_DATABASE = "@region"  # split.pairs[*].database suffix: the database is the query region's frames only
LIT_QUERY = "@lit"  # split.pairs[*].query suffix: frames darker than split.dark_below left out of queries and database


class SplitParams(Section):
    """Non-overlapping regions and the evaluation pairs (src/caevpr/datasets/split.py)."""

    reference: str | None = None
    sampling_m: float = Field(gt=0.0)
    radius_m: float = Field(gt=0.0)
    buffer_m: float = Field(ge=0.0)
    shares: Shares
    frame_window: int | tuple[int, int] = Field(
        description="frame-indexed data: correct within +-w frames, or [lo, hi] (the authors' code: [-3, 2])")
    frame_gap: int = Field(ge=0, description="frame-indexed data: frames left out between regions")
    dark_below: float = Field(default=20.0, ge=0.0, le=255.0,
                              description="a pair `query: <name>@lit` leaves out images whose mean grey level (0-255) is below this")
    pairs: list[PairParams] = Field(min_length=1)

    @field_validator("frame_window", mode="before")
    @classmethod
    def _window(cls, v):
        if isinstance(v, list):
            v = tuple(v)
        if isinstance(v, int) and not isinstance(v, bool):
            if v < 0:
                raise ValueError(f"a frame window must be >= 0, got {v}")
        elif isinstance(v, tuple):
            if len(v) != 2 or not all(isinstance(x, int) for x in v) or not v[0] <= 0 <= v[1]:
                raise ValueError(f"a frame window [lo, hi] needs integers lo <= 0 <= hi, got {list(v)}")
        else:
            raise ValueError(f"expected an integer or [lo, hi], got {v!r}")
        return v
