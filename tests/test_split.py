"""The split stage: non-overlapping regions on the paper's real RobotCar tracks, frame splits, persistence."""
import numpy as np
import pandas as pd
import pytest

from caevpr.config import params
from caevpr.datasets import split
from caevpr.datasets.traversal import EvalPair, Traversal
from caevpr.datasets.registry import Dataset
from conftest import shared

RUNS = {
    "2014-12-09-13-21-02": "sun/cloud", "2014-12-10-18-10-50": "night", "2014-12-16-18-44-24": "night",
    "2014-11-18-13-20-12": "autumn", "2015-02-03-08-45-10": "snow",
}


def split_params(**over):
    base = dict(
        reference="2014-12-09-13-21-02", sampling_m=1.0, radius_m=25.0, buffer_m=30.0,
        shares=params.Shares(train=0.7, val=0.1, test=0.2), frame_window=2, frame_gap=10,
        pairs=[params.PairParams(database="2014-12-10-18-10-50", query="2015-02-03-08-45-10"),
               params.PairParams(database="2014-12-09-13-21-02", query="2014-11-18-13-20-12")],
    )
    base.update(over)
    return params.SplitParams(**base)


@pytest.fixture(scope="module")
def robotcar_split():
    table = pd.read_csv(shared("robotcar_routes/paper_runs_utm_20m.csv"))
    travs = []
    for run, rows in table.groupby("run", sort=False):
        rows = rows.sort_values("timestamp_us")
        travs.append(Traversal(
            name=run, condition=RUNS[run], images=tuple(f"{run}/{t}.png" for t in rows["timestamp_us"]),
            positions=rows[["easting", "northing"]].to_numpy(float), timestamps=rows["timestamp_us"].to_numpy(np.int64),
        ))
    assert sorted(t.name for t in travs) == sorted(RUNS)
    sp = split_params()
    return split.split_dataset(Dataset(traversals=travs), sp), sp


def test_no_training_image_near_any_val_or_test_image(robotcar_split):
    s, sp = robotcar_split
    assert split.min_distance_between(s, "train", ("val", "test")) >= sp.buffer_m
    assert split.min_distance_between(s, "val", "test") >= sp.buffer_m
    assert sp.buffer_m >= sp.radius_m  # so no training place is a positive of any query


def test_every_run_has_all_three_regions_in_the_right_shares(robotcar_split):
    s, sp = robotcar_split
    counts = split.region_counts(s)
    for run, row in counts.iterrows():
        assert row["train"] > 0 and row["val"] > 0 and row["test"] > 0, run
        for region in ("train", "val", "test"):
            assert abs(row[f"{region}_share"] - getattr(sp.shares, region)) < 0.05, (run, region, row[f"{region}_share"])


def test_pairs_follow_the_paper(robotcar_split):
    s, _ = robotcar_split
    pair = s.pair("2014-12-10-18-10-50", "2015-02-03-08-45-10", "test")
    assert pair.meta["label"] == "dbNight vs. qSnow"
    assert len(pair.database) == len(s.traversals["2014-12-10-18-10-50"])  # the whole database traversal
    q_regions = split.region_counts(s).loc["2015-02-03-08-45-10"]
    assert pair.n_queries + pair.dropped == q_regions["test"]
    for qpos, pos in zip(pair.query.positions, pair.positives):
        d = np.linalg.norm(pair.database.positions[pos] - qpos, axis=1)
        assert len(pos) > 0 and d.max() <= 25.0


def test_sampling_keeps_one_image_per_interval():
    xs = np.arange(0, 10, 0.25)
    t = Traversal("t", "c", tuple(map(str, range(len(xs)))), positions=np.column_stack([xs, 0 * xs]))
    kept = split.subsample(t, 1.0)
    assert len(kept) == 10
    assert np.all(np.diff(kept.positions[:, 0]) >= 1.0 - 1e-9)


def test_frame_indexed_split_leaves_a_gap():
    frames = np.arange(1000)
    travs = [Traversal(n, n, tuple(f"{n}/{f}" for f in frames), frames=frames) for n in ("summer", "winter")]
    sp = split_params(reference=None, frame_gap=10,
                      pairs=[params.PairParams(database="summer", query="winter")])
    s = split.split_dataset(Dataset(traversals=travs), sp)
    lab = s.regions["winter"]
    assert (lab == "train").sum() == 700 and (lab == "val").sum() == 90 and (lab == "test").sum() == 190
    train_max = frames[lab == "train"].max()
    assert frames[lab == "val"].min() - train_max > 10
    test = s.pair("summer", "winter", "test")
    assert test.criterion == "frames -2..+2" and test.n_queries == 190


def test_the_papers_nordland_protocol_matches_the_queries_against_their_own_regions_frames(tmp_path):
    """`database: summer@region`: the database is the summer frames of the query's region (the paper's 1415 against
    1415), beside the RobotCar protocol's whole summer traversal; both pairs come from one split and survive a
    save, and Table 1 says which pair uses which."""
    frames = np.arange(1000)
    travs = [Traversal(n, n, tuple(f"{n}/{f}" for f in frames), frames=frames) for n in ("summer", "winter")]
    sp = split_params(reference=None, frame_gap=10, pairs=[params.PairParams(database="summer@region", query="winter"),
                                                           params.PairParams(database="summer", query="winter")])
    s = split.split_dataset(Dataset(traversals=travs), sp)
    for region, n in (("test", 190), ("val", 90)):
        paper, whole = s.pair("summer@region", "winter", region), s.pair("summer", "winter", region)
        assert paper.name == "summer@region__winter" and len(paper.database) == n == paper.n_queries
        assert set(paper.database.frames) == set(paper.query.frames)  # the same stretch of the journey
        assert len(whole.database) == 1000 and whole.n_queries == n
        # the same correct frames, as far as they lie in the region (numbered in each database's own rows)
        inside = set(paper.database.frames)
        assert all(np.array_equal(paper.database.frames[a], [f for f in whole.database.frames[b] if f in inside])
                   for a, b in zip(paper.positives, whole.positives))
    assert s.validation_pair("summer@region", "winter").region == "val"
    # the training validates on the whole-database pair only: adding the paper's protocol changes no training history
    assert [(p.name, p.region) for p in s.training_validation_pairs()] == [("summer__winter", "val")]
    alone = split.split_dataset(Dataset(traversals=travs), split_params(
        reference=None, frame_gap=10, pairs=[params.PairParams(database="summer@region", query="winter")]))
    assert [p.name for p in alone.training_validation_pairs()] == ["summer@region__winter"]
    t1 = split.table1(s, "train journey")
    assert list(t1["Reference images"]) == ["the val region only (the paper's Nordland protocol)",
                                            "the test region only (the paper's Nordland protocol)", "whole traversal", "whole traversal"]
    assert t1["Dataset"].iloc[0] == "dbSummer vs. qWinter (same region)"
    split.save(s, tmp_path)
    back = split.load(tmp_path).pair("summer@region", "winter", "test")
    assert back.database.images == s.pair("summer@region", "winter", "test").database.images


def test_a_lit_pair_leaves_the_dark_frames_out_of_queries_and_database_alike(tmp_path):
    """`query: winter@lit`: the images whose mean grey level is below split.dark_below (Nordland's tunnels) leave
    both sides; the pair beside it keeps them, and a query whose correct frames are all dark is dropped as unmatched."""
    import cv2

    frames = np.arange(200)
    dark = {"summer": set(range(150, 160)), "winter": set(range(152, 165))}  # a tunnel, seen a little longer in winter
    travs = []
    for season in ("summer", "winter"):
        (tmp_path / season).mkdir()
        for f in frames:
            level = 8 if f in dark[season] else 60 + f % 90
            cv2.imwrite(str(tmp_path / season / f"{f}.png"), np.full((8, 16, 3), level, np.uint8))
        travs.append(Traversal(season, season, tuple(str(tmp_path / season / f"{f}.png") for f in frames), frames=frames))
    sp = split_params(reference=None, frame_gap=2, shares=params.Shares(train=0.5, val=0.1, test=0.4),
                      pairs=[params.PairParams(database="summer", query="winter@lit"),
                             params.PairParams(database="summer", query="winter")])
    s = split.split_dataset(Dataset(traversals=travs), sp)
    lit, every = s.pair("summer", "winter@lit", "test"), s.pair("summer", "winter", "test")
    assert lit.name == "summer__winter@lit" and lit.meta["label"].endswith("(lit frames)")
    assert not set(lit.query.frames) & dark["winter"] and not set(lit.database.frames) & dark["summer"]
    assert set(every.query.frames) - set(lit.query.frames) == dark["winter"]
    assert len(lit.database) == 200 - len(dark["summer"]) and len(every.database) == 200
    # every kept query's correct frames are lit ones (the database lost the dark ones)
    assert all(not set(lit.database.frames[p]) & dark["summer"] for p in lit.positives)
    assert s.validation_pair("summer", "winter@lit").region == "val"
    assert [p.name for p in s.training_validation_pairs()] == ["summer__winter"]  # the training validates as before
    with pytest.raises(params.ParamsError, match=r"split.dark_below"):
        params.parse({**params.load().model_dump(), "split": {**params.load().split.model_dump(), "dark_below": 300}})


def test_save_and_load_round_trip(robotcar_split, tmp_path):
    s, _ = robotcar_split
    split.save(s, tmp_path)
    back = split.load(tmp_path)
    assert list(back.traversals) == list(s.traversals)
    for name in s.traversals:
        np.testing.assert_array_equal(back.regions[name], s.regions[name])
        np.testing.assert_allclose(back.traversals[name].positions, s.traversals[name].positions, atol=1e-3)
    for a, b in zip(s.pairs, back.pairs):
        assert (a.name, a.region, a.dropped) == (b.name, b.region, b.dropped)
        assert a.query.images == b.query.images
        assert all(np.array_equal(x, y) for x, y in zip(a.positives, b.positives))
    assert not list(tmp_path.glob(".*tmp*"))  # nothing half-written left behind


def test_same_place_shows_one_place_per_dataset_whatever_its_ground_truth():
    """The features stage's figure: a placed dataset at one position, a frame-indexed one at the pair's query
    and its correct match, a matrix one likewise, a training-only run nearest to the placed query."""
    east = np.arange(0.0, 100.0, 1.0)
    def run(name, dy):
        return Traversal(name, name, tuple(f"{name}/{i}" for i in range(100)), positions=np.column_stack([east, np.full(100, dy)]))

    a, b, c = run("a", 0.0), run("b", 1.0), run("c", 2.0)
    summer = Traversal("summer", "summer", tuple(f"s/{i}" for i in range(20)), frames=np.arange(20))
    winter = Traversal("winter", "winter", tuple(f"w/{i}" for i in range(20)), frames=np.arange(20))
    night = Traversal("night", "night", tuple(f"n/{i}" for i in range(5)), frames=np.arange(5))
    day = Traversal("day", "day", tuple(f"d/{i}" for i in range(5)), frames=np.arange(5))
    pairs = [EvalPair.from_radius("a__b", a, b.subset(np.arange(40, 60)), 3.0),
             EvalPair.from_frame_window("summer__winter", summer, winter.subset(np.arange(10, 20)), 0),
             EvalPair.from_matrix("night__day", night, day, np.roll(np.eye(5, dtype=bool), 1, axis=1))]
    travs = {t.name: t for t in (a, b, c, summer, winter, night, day)}
    s = split.Split(travs, {n: np.full(len(t), "test", dtype=object) for n, t in travs.items()}, pairs)
    got = split.same_place(s, travs)
    assert got["b"] == 50 and got["a"] == 50 and got["c"] == 50  # query b/50 at x = 50
    assert got["winter"] == 15 and got["summer"] == 15
    assert got["day"] == 2 and got["night"] == 3  # day's 3rd query is correct for night's 4th image


def test_route_map_draws_frame_indexed_traversals():
    """Figure 4's strips of a frame-indexed traversal (Nordland, UACampus) were invisible: a "|" marker
    with no line width draws nothing. Their test frames must colour the strip green."""
    import matplotlib

    from caevpr.report import figures

    t = Traversal("winter", "winter", tuple(f"w/{i}" for i in range(30)), frames=np.arange(30))
    fig = figures.route_map(split.Split({"winter": t}, {"winter": np.full(30, "test", dtype=object)}, []))
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    green = np.array(matplotlib.colors.to_rgb("tab:green")) * 255
    assert (np.abs(rgb - green).sum(axis=2) < 30).sum() > 100
