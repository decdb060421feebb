"""Every dataset reader, on fixtures written in the exact on-disk layout it reads, and the split it feeds."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import scipy.io
import yaml

from caevpr.config import command as configuration
from caevpr.datasets import registry
from caevpr.config import params
from caevpr.datasets import split
from caevpr.datasets.traversal import DatasetError
from caevpr.store.extract import BackboneInputs
from caevpr.datasets.images import read_image
from caevpr.datasets.robotcar import AUTHORS_CSV, IMAGE_DIR

from conftest import ROOT, shared, smooth_rgb


def _write(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rgb[:, :, ::-1] if rgb.ndim == 3 else rgb)


def _gray(rng, h=32, w=64) -> np.ndarray:
    return smooth_rgb(rng, h, w)[:, :, 0]


def _data(kind, root, traversals, **kw):
    specs = [params.TraversalParams(**t) for t in traversals]
    return params.DataParams(kind=kind, root=str(root), traversals=specs, **kw)


def _split_params(**kw):
    base = dict(reference=None, sampling_m=1.0, radius_m=25.0, buffer_m=0.0,
                shares=params.Shares(train=0.5, val=0.2, test=0.3), frame_window=2, frame_gap=0,
                pairs=[params.PairParams(database="db", query="q")])
    base.update(kw)
    return params.SplitParams(**base)


# ---------------------------------------------------------------- RobotCar, the authors' layout

def _authors_run(root: Path, name: str, types: list[int], seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    ts = 1_418_131_262_000_000 + 1_000_000 * np.arange(len(types))
    for t in ts:
        _write(root / name / IMAGE_DIR / f"{t}.jpg", smooth_rgb(rng))
    table = pd.DataFrame({"timestamps": ts, "x": 620_000.0 + 1.0 * np.arange(len(types)), "y": 5_735_000.0,
                          "degree": 90.0, "dataset_type": types})
    table.to_csv(root / name / AUTHORS_CSV, index=False)
    return table


def test_authors_layout_gives_the_split_its_regions(tmp_path):
    types = [2, 2, 2, 2, 3, 3, 1, 1, 1, 1]
    _authors_run(tmp_path, "db", types, seed=1)
    _authors_run(tmp_path, "q", types, seed=2)
    ds = registry.open_dataset(_data("robotcar_authors", tmp_path, [{"name": "db", "condition": "night"},
                                                                     {"name": "q", "condition": "snow"}]))
    s = split.split_dataset(ds, _split_params())
    assert s.how == "given by the dataset"
    assert list(s.regions["q"]) == ["train"] * 4 + ["val"] * 2 + ["test"] * 4
    test = s.pair("db", "q", "test")
    assert test.n_queries == 4 and len(test.database) == 10  # database = the whole traversal
    assert read_image(ds.traversals[0].images[0]).shape == (48, 64, 3)  # jpg: already RGB, no demosaicing


def test_authors_layout_errors_name_the_file(tmp_path):
    _authors_run(tmp_path, "run", [2, 1, 3])
    spec = [{"name": "run", "condition": "x"}, {"name": "other", "condition": "y"}]
    (tmp_path / "run" / IMAGE_DIR / "1418131263000000.jpg").unlink()
    with pytest.raises(DatasetError, match=r"pr_dataset.csv: 1 of 3 rows have no image.*1418131263000000\.jpg"):
        registry.open_dataset(_data("robotcar_authors", tmp_path, spec))
    _authors_run(tmp_path / "b", "run", [2, 1, 7])
    with pytest.raises(DatasetError, match=r"dataset_type values \[7\]"):
        registry.read_one(_data("robotcar_authors", tmp_path / "b", spec), False, False, {}, "data")
    table = _authors_run(tmp_path / "c", "run", [2, 1, 3])
    pd.concat([table, table.iloc[:1]]).to_csv(tmp_path / "c" / "run" / AUTHORS_CSV, index=False)
    with pytest.raises(DatasetError, match=r"duplicate timestamp"):
        registry.read_one(_data("robotcar_authors", tmp_path / "c", spec), False, False, {}, "data")


# ---------------------------------------------------------------- Nordland

def _seasons(root: Path, numbers, seasons=("summer", "winter"), name="images-{:05d}.png", seed=0):
    rng = np.random.default_rng(seed)
    for s in seasons:
        for n in numbers:
            _write(root / s / name.format(n), _gray(rng))


def test_nordland_season_folders_frames_and_window(tmp_path):
    _seasons(tmp_path, range(10, 410, 10))  # every 10th frame, as in nordland_trimmed
    ds = registry.open_dataset(_data("nordland", tmp_path, [{"name": "db", "condition": "summer", "folder": "summer"},
                                                            {"name": "q", "condition": "winter", "folder": "winter"}]))
    db, q = ds.traversals
    assert list(db.frames) == list(range(40)) and list(q.frames) == list(range(40))  # numbers / common step 10
    s = split.split_dataset(ds, _split_params(frame_gap=2))
    assert s.how == "by frame ranges"
    test = s.pair("db", "q", "test")
    f = test.query.frames[0]
    assert set(db.frames[test.positives[0]]) == {x for x in range(f - 2, f + 3) if 0 <= x < 40}
    # the authors' window -3..+2
    s = split.split_dataset(ds, _split_params(frame_window=(-3, 2)))
    p = s.pair("db", "q", "test")
    assert set(db.frames[p.positives[0]]) == set(range(p.query.frames[0] - 3, p.query.frames[0] + 3)) & set(range(40))


def test_grayscale_images_of_any_size_become_three_channels_at_the_input_size(tmp_path):
    _seasons(tmp_path, [1, 2], seasons=("s",))
    path = str(tmp_path / "s" / "images-00001.png")
    assert cv2.imread(path, cv2.IMREAD_UNCHANGED).ndim == 2
    rgb = read_image(path)
    assert rgb.shape == (32, 64, 3) and (rgb[..., 0] == rgb[..., 2]).all()
    _, x = BackboneInputs([path], "rgb", 240, 320)[0]
    assert tuple(x.shape) == (3, 240, 320)


def test_nordland_reference_live_and_groundtruth_csv(tmp_path):
    rng = np.random.default_rng(0)
    for i in range(12):
        _write(tmp_path / "Reference" / f"{i:04d}.png", _gray(rng))
        _write(tmp_path / "Live" / f"live_{i:04d}.png", _gray(rng))
    shift = {i: min(i + 1, 11) for i in range(12)}  # live i shows the place of reference i+1
    pd.DataFrame({"Live": [f"live_{i:04d}.png" for i in shift], "Reference": [f"{j:04d}" for j in shift.values()]}).to_csv(
        tmp_path / "GroundTruth.csv", index=False)
    spec = [{"name": "db", "condition": "summer", "folder": "Reference"}, {"name": "q", "condition": "winter", "folder": "Live"}]
    ds = registry.open_dataset(_data("nordland", tmp_path, spec))
    assert list(ds.traversals[1].frames) == [shift[i] for i in range(12)]
    rows = pd.read_csv(tmp_path / "GroundTruth.csv").iloc[:-2]
    rows.to_csv(tmp_path / "GroundTruth.csv", index=False)
    with pytest.raises(DatasetError, match=r"GroundTruth.csv: missing rows for 2 of 12 Live images \(first: live_0010.png\)"):
        registry.open_dataset(_data("nordland", tmp_path, spec))


def test_nordland_vpr_datasets_downloader_layout(tmp_path):
    rng = np.random.default_rng(0)
    for folder in ("database", "queries"):
        for n in range(6):
            _write(tmp_path / "images/test" / folder / f"@0@{n * 25 / 10.5:.1f}@@@@@{n}@@@@@@@@.jpg", _gray(rng))
    ds = registry.open_dataset(_data("nordland", tmp_path, [{"name": "db", "condition": "summer", "folder": "images/test/database"},
                                                            {"name": "q", "condition": "winter", "folder": "images/test/queries"}]))
    assert list(ds.traversals[0].frames) == list(range(6)) == list(ds.traversals[1].frames)


def test_nordland_bad_folders_are_named(tmp_path):
    spec = [{"name": "summer", "condition": "summer"}, {"name": "winter", "condition": "winter"}]
    _seasons(tmp_path, [1, 2, 3])
    (tmp_path / "winter" / "notes.txt").write_text("x")
    with pytest.raises(DatasetError, match=r"notes.txt: not an image file"):
        registry.open_dataset(_data("nordland", tmp_path, spec))
    (tmp_path / "winter" / "notes.txt").unlink()
    _write(tmp_path / "winter" / "frame-00002.png", _gray(np.random.default_rng(1)))
    with pytest.raises(DatasetError, match=r"winter: two images carry frame number 2"):
        registry.open_dataset(_data("nordland", tmp_path, spec))
    empty = tmp_path / "e"
    (empty / "summer").mkdir(parents=True)
    (empty / "winter").mkdir()
    with pytest.raises(DatasetError, match=r"summer: no images"):
        registry.open_dataset(_data("nordland", empty, spec))


def test_real_nordland_reads_as_distributed():
    root = shared("nordland_trimmed")
    ds = registry.open_dataset(_data("nordland", root, [{"name": "summer", "condition": "summer"},
                                                         {"name": "winter", "condition": "winter"}]),
                               check_images=False)
    summer, winter = ds.traversals
    assert len(summer) == len(winter) == 3576
    assert list(summer.frames[:3]) == [0, 1, 2] and summer.frames[-1] == 3575  # images-00010 ... 35760, step 10
    assert Path(summer.images[5]).name == Path(winter.images[5]).name == "images-00060.png"


# ---------------------------------------------------------------- UACampus, @utm@ folders, VPR-Bench

def _folder(path: Path, names, seed=0):
    rng = np.random.default_rng(seed)
    for n in names:
        _write(path / n, smooth_rgb(rng))


def test_uacampus_gt_mat(tmp_path):
    n = 7
    _folder(tmp_path / "database/images", [f"{i}.jpg" for i in range(n)], 1)
    _folder(tmp_path / "query/images", [f"{i}.jpg" for i in range(n)], 2)
    gt = np.eye(n, dtype=np.uint8)
    gt[3, 4] = 1
    scipy.io.savemat(tmp_path / "gt.mat", {"gt": gt})
    spec = [{"name": "db", "condition": "night"}, {"name": "q", "condition": "day"}]
    ds = registry.open_dataset(_data("uacampus", tmp_path, spec), check_images=False)
    assert Path(ds.traversals[0].images[2]).name == "2.jpg"
    s = split.split_dataset(ds, _split_params())
    for p in s.pairs:
        rows = [int(Path(x).stem) for x in p.query.images]
        assert [list(pos) for pos in p.positives] == [list(np.flatnonzero(gt[r])) for r in rows]
    assert s.pair("db", "q", "test").criterion == "ground-truth matrix"
    scipy.io.savemat(tmp_path / "gt.mat", {"gt": np.eye(n + 1)})
    with pytest.raises(DatasetError, match=r"gt.mat: ground-truth matrix has shape \(8, 8\), expected \(7, 7\)"):
        registry.open_dataset(_data("uacampus", tmp_path, spec), check_images=False)
    (tmp_path / "gt.mat").write_bytes(b"MATLAB 5.0 truncated")
    with pytest.raises(DatasetError, match=r"gt.mat: cannot be read"):
        registry.open_dataset(_data("uacampus", tmp_path, spec), check_images=False)


def test_utm_folders_positions_and_radius(tmp_path):
    east = 500_000 + np.arange(0, 200, 10.0)
    for folder, seed in (("database", 1), ("queries", 2)):
        _folder(tmp_path / folder, [f"@{e:.2f}@4000000.00@30@U@@@@@@@@@@@.jpg" for e in east], seed)
    spec = [{"name": "db", "condition": "a", "folder": "database"}, {"name": "q", "condition": "b", "folder": "queries"}]
    ds = registry.open_dataset(_data("utm_folders", tmp_path, spec))
    assert np.allclose(ds.traversals[1].positions[:, 0], east)
    s = split.split_dataset(ds, _split_params(radius_m=15.0, buffer_m=0.0))
    p = s.pair("db", "q", "test")
    assert all(len(pos) == 3 or len(pos) == 2 for pos in p.positives)  # +-10 m neighbours within 15 m
    (tmp_path / "queries" / "photo.jpg").write_bytes((tmp_path / "queries").iterdir().__next__().read_bytes())
    with pytest.raises(DatasetError, match=r"photo.jpg: file name does not carry @<utm_east>@<utm_north>@"):
        registry.open_dataset(_data("utm_folders", tmp_path, spec))


def test_vpr_bench_ground_truth_new_npy(tmp_path):
    _folder(tmp_path / "ref", [f"{i:03d}.jpg" for i in range(6)], 1)
    _folder(tmp_path / "query", [f"{i:03d}.jpg" for i in range(4)], 2)
    rows = np.empty((4, 2), dtype=object)
    for i in range(4):
        rows[i, 0], rows[i, 1] = i, [i, i + 1]
    np.save(tmp_path / "ground_truth_new.npy", rows, allow_pickle=True)
    spec = [{"name": "db", "condition": "a"}, {"name": "q", "condition": "b"}]
    ds = registry.open_dataset(_data("vpr_bench", tmp_path, spec), check_images=False)
    assert ds.ground_truth[0].matrix.sum() == 8 and ds.ground_truth[0].matrix[2, 3]
    rows[3, 1] = [9]
    np.save(tmp_path / "ground_truth_new.npy", rows, allow_pickle=True)
    with pytest.raises(DatasetError, match=r"ground_truth_new.npy: row \[3, \[9\]\] indexes outside"):
        registry.open_dataset(_data("vpr_bench", tmp_path, spec), check_images=False)


def test_evaluation_only_datasets_are_all_test_and_never_trained_on(tmp_path):
    _seasons(tmp_path / "main", range(1, 41))
    _folder(tmp_path / "campus/database/images", [f"{i}.jpg" for i in range(5)], 1)
    _folder(tmp_path / "campus/query/images", [f"{i}.jpg" for i in range(5)], 2)
    scipy.io.savemat(tmp_path / "campus/gt.mat", {"gt": np.eye(5)})
    data = _data("nordland", tmp_path / "main", [{"name": "summer", "condition": "summer"}, {"name": "winter", "condition": "winter"}],
                 test_datasets=[params.TestDatasetParams(kind="uacampus", root=str(tmp_path / "campus"), environment="campus",
                                                         traversals=[params.TraversalParams(name="night", condition="night"),
                                                                     params.TraversalParams(name="day", condition="day")])])
    ds = registry.open_dataset(data)
    assert ds.test_only == {"night", "day"}
    s = split.split_dataset(ds, _split_params(pairs=[params.PairParams(database="summer", query="winter"),
                                                     params.PairParams(database="night", query="day")]))
    assert set(s.regions["day"]) == {"test"} and set(s.regions["night"]) == {"test"}
    assert [(p.name, p.region) for p in s.pairs] == [("summer__winter", "val"), ("summer__winter", "test"), ("night__day", "test")]
    assert s.pair("night", "day").n_queries == 5
    assert "campus" in split.table1(s, "unused").to_string()
    split.save(s, tmp_path / "out")
    back = split.load(tmp_path / "out")
    assert [list(map(list, p.positives)) for p in back.pairs] == [list(map(list, p.positives)) for p in s.pairs]
    with pytest.raises(ValueError, match=r"gt.mat gives the ground truth the other way round"):
        split.split_dataset(ds, _split_params(pairs=[params.PairParams(database="day", query="night")]))


# ---------------------------------------------------------------- Gardens Point Walking

GARDENS = [{"name": "day_left", "condition": "day"}, {"name": "day_right", "condition": "day"},
           {"name": "night_right", "condition": "night"}]
GARDENS_PAIRS = [params.PairParams(database="day_left", query="night_right"),
                 params.PairParams(database="day_right", query="night_right"),
                 params.PairParams(database="day_left", query="day_right")]


def test_gardens_point_is_read_by_place_index_as_an_evaluation_only_dataset(tmp_path):
    _seasons(tmp_path / "nordland", range(1, 41))
    for t in GARDENS:
        _folder(tmp_path / "gp" / t["name"], [f"Image{i:03d}.jpg" for i in range(12)], len(t["name"]))
    data = _data("nordland", tmp_path / "nordland", [{"name": "summer", "condition": "summer"}, {"name": "winter", "condition": "winter"}],
                 test_datasets=[params.TestDatasetParams(kind="gardens_point", root=str(tmp_path / "gp"), environment="campus",
                                                         traversals=[params.TraversalParams(**t) for t in GARDENS])])
    ds = registry.open_dataset(data)
    assert ds.test_only == {"day_left", "day_right", "night_right"}
    assert list(ds.traversals[2].frames) == list(range(12)) and Path(ds.traversals[2].images[10]).name == "Image010.jpg"
    s = split.split_dataset(ds, _split_params(pairs=[params.PairParams(database="summer", query="winter"), *GARDENS_PAIRS]))
    p = s.pair("day_right", "night_right")
    assert p.n_queries == 12 and p.criterion == "frames -2..+2"
    assert [list(pos) for pos in p.positives][:3] == [[0, 1, 2], [0, 1, 2, 3], [0, 1, 2, 3, 4]]
    assert [q.name for q in s.pairs if q.region == "val"] == ["summer__winter"]  # only the split dataset validates
    (tmp_path / "gp/day_left/Image011.jpg").rename(tmp_path / "gp/day_left/frame11.jpg")
    with pytest.raises(DatasetError, match=r"day_left/frame11.jpg: not named ImageNNN.jpg"):
        registry.open_dataset(data)


def test_gardens_point_frame_window_is_vpr_benchs_ground_truth():
    """The real folder, evaluation-only beside real Nordland (configs/real.yaml): three traversals of 200 places,
    and the 2-frame window gives exactly VPR-Bench's file."""
    root = shared("gardens_point_walking")
    data = _data("nordland", shared("nordland_trimmed"), [{"name": "summer", "condition": "summer"},
                                                          {"name": "winter", "condition": "winter"}],
                 test_datasets=[params.TestDatasetParams(kind="gardens_point", root=str(root), environment="campus",
                                                         traversals=[params.TraversalParams(**t) for t in GARDENS])])
    ds = registry.open_dataset(data, check_images=False)
    assert [len(t) for t in ds.traversals[2:]] == [200, 200, 200]
    s = split.split_dataset(ds, _split_params(pairs=GARDENS_PAIRS))
    vpr_bench = np.load(root / "ground_truth_vprbench.npy", allow_pickle=True)
    want = [sorted(i for i in refs if i < 200) for _, refs in sorted(vpr_bench, key=lambda r: r[0])]  # 200, 201 do not exist
    for p in GARDENS_PAIRS:
        pair = s.pair(p.database, p.query)
        assert pair.n_queries == 200 and [list(pos) for pos in pair.positives] == want


# ---------------------------------------------------------------- ready configurations

def test_paper_config_lists_everything_missing_up_front(tmp_path, capsys):
    raw = yaml.safe_load((ROOT / "configs/paper.yaml").read_text())
    raw["data"]["root"] = str(tmp_path / "robotcar")
    for d in raw["data"]["test_datasets"]:
        d["root"] = str(tmp_path / Path(d["root"]).name)
    (tmp_path / "paper.yaml").write_text(yaml.safe_dump(raw))
    target = tmp_path / "params.yaml"
    assert configuration.main([str(tmp_path / "paper.yaml"), "--to", str(target)]) == 1
    err = capsys.readouterr().err
    assert "nothing was changed" in err and not target.exists()
    assert f"dataset root {tmp_path / 'robotcar'} not found" in err
    assert "data.test_datasets[0] (nordland)" in err and "data.test_datasets[1] (uacampus)" in err
    assert "evaluate.netvlad" in err
    (tmp_path / "robotcar").mkdir()
    assert configuration.main([str(tmp_path / "paper.yaml"), "--check"]) == 1
    err = capsys.readouterr().err
    assert "2014-12-09-13-21-02/gps/ins.csv not found" in err  # looks inside the root for every run


@pytest.mark.parametrize("name", ["paper", "nordland", "real"])
def test_ready_configs_are_valid_params(name):
    P = params.load(ROOT / "configs" / f"{name}.yaml")
    assert P.train.epochs >= 20  # full-length training, not a miniature (real.yaml: 20, from its run's curve)


def test_corrupt_image_is_named(tmp_path):
    from caevpr.datasets.images import UnreadableImageError

    _seasons(tmp_path, [1, 2, 3])
    (tmp_path / "winter" / "images-00002.png").write_bytes(b"this is not a PNG file at all" * 10)
    with pytest.raises(UnreadableImageError, match=r"winter/images-00002.png: unreadable image"):
        registry.open_dataset(_data("nordland", tmp_path, [{"name": "summer", "condition": "summer"},
                                                           {"name": "winter", "condition": "winter"}]))
