"""The split stage: non-overlapping regions on the paper's real RobotCar tracks, frame splits, persistence."""
import numpy as np
import pandas as pd
import pytest

from caevpr import params, split
from caevpr.data import Traversal
from caevpr.datasets import Dataset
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
