"""CAE training: training region only, reproducible, resumable after SIGKILL or a full disk, and stopping on divergence."""
import errno
import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from caevpr.store import features as F
from caevpr.datasets import split as S
from caevpr.methods import cae_whiten
from caevpr.stages import train
from caevpr.config import params
from caevpr.store import mapsets
from caevpr.store import checkpoints
from caevpr.models import cae
from caevpr.datasets.traversal import EvalPair, Traversal
from caevpr.run.atomic import DiskFull, size
from caevpr.config.params import TrainParams
from conftest import ROOT

SHAPE = (8, 16, 12)  # the smallest grid family the CAE takes: fast to train
N = 40


def _store(path: Path, maps: np.ndarray, images: list[str]) -> F.FeatureStore:
    path.mkdir(parents=True)
    np.save(path / F.MAPS, maps.astype(np.float16))
    index = {"version": F.FORMAT_VERSION, "backbone": "synthetic", "weights": "random:seed=0", "preprocess": "none",
             "height": 0, "width": 0, "precision": "fp32", "dtype": "float16", "shape": list(maps.shape),
             "image_format": "rgb", "images": images}
    (path / F.INDEX).write_text(json.dumps(index))
    return F.open_store(path)


def _world(root: Path, corrupt: bool = False):
    """Two traversals of N places known by frame: maps = place pattern + condition noise; a saved split."""
    rng = np.random.default_rng(0)
    places = rng.normal(size=(N, *SHAPE))
    stores, travs = {}, {}
    for k, name in enumerate(("day", "night")):
        images = [f"{name}/{i:03d}.png" for i in range(N)]
        maps = places + 0.6 * rng.normal(size=places.shape) + k
        if corrupt:
            maps[3] = np.nan
        stores[name] = _store(root / "features" / name, maps, images)
        travs[name] = Traversal(name, name, tuple(images), frames=np.arange(N))
    labels = np.array(["train"] * 24 + ["buffer"] * 4 + ["val"] * 4 + ["test"] * 8, dtype=object)
    regions = {n: labels.copy() for n in travs}
    pairs = [EvalPair.from_frame_window("day__night", travs["day"], travs["night"].subset(labels == r), 1, region=r,
                                        meta={"label": "dbDay vs. qNight"}) for r in ("val", "test")]
    split = S.Split(travs, regions, pairs)
    S.save(split, root / "split")
    return S.load(root / "split"), {n: F.open_store(root / "features" / n) for n in travs}


def _params(**kw) -> TrainParams:
    base = dict(backbones=["efficientnet_lite0"], d1=[4], d2=[4], d3=[4], variants=["c1"], epochs=4, batch_size=16,
                lr=1e-3, seeds=[43], eval_every=2, fast=False)
    return TrainParams(**{**base, **kw})


CFG = params.TrainConfig("synthetic", 4, 4, 4)


def _run(root: Path, out: str, tp: TrainParams, corrupt: bool = False, progress=None) -> train.Result:
    split, stores = _world(root, corrupt) if not (root / "split").exists() else (S.load(root / "split"), {
        n: F.open_store(root / "features" / n) for n in ("day", "night")})
    val_pairs = [p for p in split.pairs if p.region == "val"]
    return train.train(CFG, tp, mapsets.region_set(split, stores, "train"), mapsets.region_set(split, stores, "val"), val_pairs,
                   stores, root / out, progress=progress)


def _weights(folder: Path) -> dict:
    return torch.load(folder / checkpoints.LAST, weights_only=True)["model"]


def test_training_reads_only_training_region_maps(tmp_path):
    split, stores = _world(tmp_path)
    ts = mapsets.region_set(split, stores, "train")
    assert len(ts) == 48
    for s_idx, row in zip(ts.which, ts.rows):
        name = ts.stores[s_idx].path.name
        assert split.regions[name][row] == "train"


def test_same_seed_same_data_gives_identical_weights_and_metrics(tmp_path):
    a = _run(tmp_path, "a", _params())
    b = _run(tmp_path, "b", _params())
    for k, v in _weights(tmp_path / "a").items():
        assert torch.equal(v, _weights(tmp_path / "b")[k]), k
    cols = ["epoch", "train_loss", "val_loss", "val_r1", "val_r5"]
    assert a.history[cols].equals(b.history[cols])
    assert a.history["train_loss"].iloc[-1] < a.history["train_loss"].iloc[1]  # it learns
    assert list(a.history["epoch"]) == [0, 1, 2, 3, 4]
    assert a.history["val_r1"].notna().tolist() == [True, False, True, False, True]
    assert (tmp_path / "a" / checkpoints.BEST).is_file() and a.summary["best_epoch"] in (2, 4)


KILLED_RUN = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from pathlib import Path
import test_train as t

def die(row):
    if row["epoch"] == 2:
        os.kill(os.getpid(), signal.SIGKILL)

t._run(Path({root!r}), "killed", t._params(), progress=die)
"""


def test_a_killed_run_resumes_and_ends_with_the_same_weights(tmp_path):
    whole = _run(tmp_path, "whole", _params())
    script = KILLED_RUN.format(tests=str(ROOT / "tests"), root=str(tmp_path))
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert not (tmp_path / "killed" / checkpoints.LAST).exists()  # nothing final was published
    state = torch.load(tmp_path / "killed" / checkpoints.STATE, weights_only=True)
    assert state["epoch"] == 2
    resumed = _run(tmp_path, "killed", _params())
    for k, v in _weights(tmp_path / "whole").items():
        assert torch.equal(v, _weights(tmp_path / "killed")[k]), k
    cols = ["epoch", "train_loss", "val_loss", "val_r1", "val_r5"]
    assert resumed.history[cols].equals(whole.history[cols])


def test_a_full_disk_at_a_checkpoint_stops_with_one_line_and_the_rerun_resumes(tmp_path, monkeypatch, capsys):
    """ENOSPC injected while epoch 3's checkpoint is written (after 1000 of its bytes): one line naming the
    folder, the checkpoint's size and the free space; epoch 2's checkpoint is kept whole; the rerun resumes it
    and ends with the weights of an uninterrupted run."""
    whole = _run(tmp_path, "whole", _params())
    real = torch.save

    def full_at_epoch_3(obj, f, *args, **kwargs):
        if isinstance(obj, dict) and obj.get("epoch") == 3 and "optimizer" in obj:
            Path(f).write_bytes(b"x" * 1000)
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(obj, f, *args, **kwargs)

    monkeypatch.setattr(train.torch, "save", full_at_epoch_3)
    with pytest.raises(DiskFull) as err:
        _run(tmp_path, "full", _params())
    folder = tmp_path / "full"
    state = torch.load(folder / checkpoints.STATE, weights_only=True)
    needed = checkpoints._tensor_bytes({"model": state["model"], "optimizer": state["optimizer"]})
    assert str(err.value).startswith(f"{folder}: disk full: writing {checkpoints.STATE} needed {size(needed)}, ")
    assert "rerun: it resumes where it stopped" in str(err.value) and "\n" not in str(err.value)
    assert state["epoch"] == 2 and not list(folder.glob(".*tmp*")) and not (folder / checkpoints.LAST).exists()
    monkeypatch.setattr(train.torch, "save", real)
    capsys.readouterr()
    resumed = _run(tmp_path, "full", _params())
    assert "after epoch 2 of 4" in capsys.readouterr().out
    for k, v in _weights(tmp_path / "whole").items():
        assert torch.equal(v, _weights(folder)[k]), k
    assert resumed.history["val_r1"].equals(whole.history["val_r1"])


def test_more_epochs_continue_from_the_checkpoint(tmp_path):
    _run(tmp_path, "short", _params(epochs=2))
    longer = _run(tmp_path, "short", _params(epochs=4))
    _run(tmp_path, "whole", _params(epochs=4))
    assert len(longer.history) == 5
    for k, v in _weights(tmp_path / "whole").items():
        assert torch.equal(v, _weights(tmp_path / "short")[k]), k


def test_other_settings_do_not_resume_a_checkpoint(tmp_path, capsys):
    _run(tmp_path, "run", _params(epochs=2))
    _run(tmp_path, "run", _params(epochs=2, lr=2e-3))
    assert "training from scratch" in capsys.readouterr().out


def test_nan_loss_stops_naming_the_configuration_and_epoch(tmp_path):
    with pytest.raises(train.TrainingDiverged, match=r"synthetic_4-4-4_c1_s43: training loss became nan at epoch 1"):
        _run(tmp_path, "nan", _params(), corrupt=True)


def _with_jittered_copies(root: Path, split, stores: dict, k: int) -> dict:
    """k jittered copies of each traversal's training maps (`<name>~jitter<c>`): copy c adds 1000 * c to the maps,
    so that a read map says which copy it came from."""
    out = dict(stores)
    for name in list(stores):
        train = split.in_region(name, "train")
        maps = stores[name].read(stores[name].rows(train.images)).astype(np.float32)
        for c in range(1, k + 1):
            out[f"{name}{F.JITTER}{c}"] = _store(root / "features" / f"{name}{F.JITTER}{c}", maps + 1000 * c, list(train.images))
    return out


def test_jittered_copies_stay_out_of_the_plain_training_and_validation_sets(tmp_path):
    split, stores = _world(tmp_path)
    stores = _with_jittered_copies(tmp_path, split, stores, 2)
    plain = mapsets.region_set(split, stores, "train")
    assert len(plain) == 48 and all(F.JITTER not in s.path.name for s in plain.stores)
    assert len(mapsets.region_set(split, stores, "val")) == 8


def test_the_jitter_draw_shows_each_place_once_per_epoch_in_a_copy_drawn_anew_each_epoch(tmp_path):
    """The authors' augmentation at a plain epoch's cost (mapsets.JitterDraw): every training place once per epoch, in
    one of the K cached copies; the copies differ from epoch to epoch, and the same seed draws the same ones."""
    split, stores = _world(tmp_path)
    stores = _with_jittered_copies(tmp_path, split, stores, 4)
    draw = mapsets.jitter_draw(split, stores)
    plain = mapsets.region_set(split, stores, "train")
    assert len(draw) == len(plain) == 48 and draw.shape == plain.shape
    base = plain.read(np.arange(48)).numpy()
    copies = []
    for epoch in (1, 2, 3):
        maps = draw.for_epoch(43, epoch).read(np.arange(48)).numpy()
        copy = np.rint((maps - base).mean(axis=(1, 2, 3)) / 1000).astype(int)  # which copy each place came from
        assert set(copy) <= {1, 2, 3, 4}  # never the unjittered map
        np.testing.assert_allclose(maps, base + 1000 * copy[:, None, None, None], atol=1.0)  # each place once, itself
        assert np.array_equal(copy - 1, draw.drawn(43, epoch))
        copies.append(copy)
    assert not np.array_equal(copies[0], copies[1]) and not np.array_equal(copies[1], copies[2])
    assert len(set(copies[0])) == 4  # 48 draws use every copy
    again = mapsets.jitter_draw(split, stores)
    assert all(np.array_equal(again.drawn(43, e), c - 1) for e, c in zip((1, 2, 3), copies))
    assert not np.array_equal(again.drawn(44, 1), copies[0] - 1)
    assert draw.fingerprint() == again.fingerprint() != plain.fingerprint()


def test_a_recipe_with_jitter_trains_on_the_drawn_copies_and_resumes_to_the_same_weights(tmp_path):
    split, stores = _world(tmp_path)
    stores = _with_jittered_copies(tmp_path, split, stores, 2)
    cfg = params.TrainConfig("synthetic", 4, 4, 4, recipe="authors")
    assert cfg.name == "synthetic_4-4-4_c1_authors_s43" and "recipe" not in train.shape_of(CFG)
    val_pairs = [p for p in split.pairs if p.region == "val"]

    def run(out, epochs):
        return train.train(cfg, _params(epochs=epochs), mapsets.jitter_draw(split, stores), mapsets.region_set(split, stores, "val"),
                       val_pairs, stores, tmp_path / out)

    whole = run("whole", 3)
    run("pieces", 2)
    run("pieces", 3)
    for k, v in _weights(tmp_path / "whole").items():
        assert torch.equal(v, _weights(tmp_path / "pieces")[k]), k
    plain = train.train(cfg, _params(epochs=3), mapsets.region_set(split, stores, "train"), mapsets.region_set(split, stores, "val"),
                    val_pairs, stores, tmp_path / "plain")
    assert whole.summary["train_loss"] != plain.summary["train_loss"]



def test_a_jitter_recipe_makes_its_copies_only_while_it_trains_and_reloads_without_them(tmp_path):
    """train.DeferredJitter: the copies' planned identities give the fingerprint of the copies once made, so a
    finished CAE reloads without them; a training with epochs left makes them once (to the weights of training on
    them directly) and removes them when it is done."""
    from dataclasses import replace
    from types import SimpleNamespace

    split, stores = _world(tmp_path)
    with_copies = _with_jittered_copies(tmp_path, split, stores, 2)
    folder = tmp_path / "model" / train.JITTERED
    deferred = train.deferred_jitter(SimpleNamespace(jitter_copies=2), None, split, stores, folder)
    direct = mapsets.jitter_draw(split, with_copies)
    assert deferred.fingerprint() == direct.fingerprint() and len(deferred) == len(direct) and deferred.shape == direct.shape
    assert not folder.exists()  # nothing made yet
    made = []

    def make():  # what deferred.make does, from the synthetic copies (it extracts images with the backbone)
        folder.mkdir(parents=True, exist_ok=True)
        made.append(1)
        return direct

    cfg = params.TrainConfig("synthetic", 4, 4, 4, recipe="authors")
    val, val_pairs = mapsets.region_set(split, stores, "val"), [p for p in split.pairs if p.region == "val"]
    run = lambda out, epochs: train.train(cfg, _params(epochs=epochs), replace(deferred, make=make), val, val_pairs,  # noqa: E731
                                          stores, tmp_path / out)
    run("model", 2)
    assert made == [1] and not folder.exists()  # made for the training, removed once it was done
    run("model", 2)
    assert made == [1]  # the finished CAE reloads: nothing made
    train.train(cfg, _params(epochs=2), direct, val, val_pairs, stores, tmp_path / "direct")
    for k, v in _weights(tmp_path / "direct").items():
        assert torch.equal(v, _weights(tmp_path / "model")[k]), k
    assert torch.load(tmp_path / "model" / "state.pt", weights_only=False)["identity"]["train_maps"] == direct.fingerprint()

def test_an_evaluation_only_traversal_adds_no_maps_and_does_not_stop_training_sets(tmp_path):
    """data.test_datasets: their traversals are all test images, so the training and validation sets skip
    them (the train stage used to stop in Traversal.subset on their empty training region)."""
    split, stores = _world(tmp_path)
    extra = Traversal("campus", "day", tuple(f"campus/{i}.png" for i in range(6)), frames=np.arange(6))
    split = S.Split({**split.traversals, "campus": extra}, {**split.regions, "campus": np.full(6, "test", dtype=object)},
                    split.pairs)
    stores["campus"] = _store(tmp_path / "features" / "campus", np.zeros((6, *SHAPE)), list(extra.images))
    assert len(mapsets.region_set(split, stores, "train")) == 48 and len(mapsets.region_set(split, stores, "val")) == 8
    assert len(mapsets.region_set(split, stores, "test")) == 16 + 6


def test_a_traversal_in_no_pair_has_its_validation_maps_cached(tmp_path):
    """The paper's second night run only trains (it is in no pair): the features stage must still cache its
    validation images, which the validation loss reads (the train stage stopped on them missing)."""
    split, _ = _world(tmp_path)
    extra = Traversal("night2", "night", tuple(f"night2/{i:03d}.png" for i in range(N)), frames=np.arange(N))
    split = S.Split({**split.traversals, "night2": extra}, {**split.regions, "night2": split.regions["day"].copy()},
                    split.pairs)
    used = split.used()
    assert set(used["night2"].images) == set(split.in_region("night2", "train").images) | set(split.in_region("night2", "val").images)
    stores = {n: _store(tmp_path / "used" / n, np.zeros((len(t), *SHAPE)), list(t.images)) for n, t in used.items()}
    assert len(mapsets.region_set(split, stores, "val")) == 3 * 4 and len(mapsets.region_set(split, stores, "train")) == 3 * 24


def test_a_checkpoint_of_older_code_is_not_resumed(tmp_path, capsys, monkeypatch):
    _run(tmp_path, "run", _params(epochs=2))
    monkeypatch.setattr(train, "CODE_VERSION", train.CODE_VERSION + 1)
    _run(tmp_path, "run", _params(epochs=2))
    assert "training from scratch" in capsys.readouterr().out


def test_training_uses_bf16_only_where_the_hardware_has_it(monkeypatch):
    """On a CPU without native bf16, bf16 autocast is emulated (3x slower than fp32): train.fast then means fp32."""
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    monkeypatch.setattr(train, "bf16_supported", lambda: False)
    assert train.training_precision(True, cpu) == "fp32" and train.training_precision(True, cuda) == "bf16-autocast"
    monkeypatch.setattr(train, "bf16_supported", lambda: True)
    assert train.training_precision(True, cpu) == "bf16-autocast" and train.training_precision(False, cpu) == "fp32"


def test_pairs_sharing_a_database_describe_it_once_with_the_same_recall(tmp_path, monkeypatch):
    split, stores = _world(tmp_path)
    val = next(p for p in split.pairs if p.region == "val")
    twin = EvalPair("day__night_again", val.database, val.query, val.positives, region="val")
    model = cae.CAE(cae.CAEConfig(SHAPE, 4, 4, 4, "c1")).eval()
    alone = [train.pair_recall(model, stores, p) for p in (val, twin)]
    described = []
    real = train.describe
    monkeypatch.setattr(train, "describe", lambda m, s, t: described.append(t.name) or real(m, s, t))
    cache = {}
    shared = [train.pair_recall(model, stores, p, cache=cache) for p in (val, twin)]
    assert shared == alone
    assert sorted(described) == ["day", "night"]  # the database and the queries once each, not twice


def test_a_c1_caes_whitening_is_made_once_from_its_weights_and_maps_as_the_evaluation_would_fit_it(tmp_path, monkeypatch):
    """cae_whiten.code_whitening (the train stage): the PCA of the CAE's codes of the training maps, saved in its folder;
    the same as fitting it in the evaluate stage, taken up again only for the same weights and maps."""
    from caevpr.models import pca
    from caevpr.store import checkpoints

    _run(tmp_path, "run", _params(epochs=1))
    split, stores = S.load(tmp_path / "split"), {n: F.open_store(tmp_path / "features" / n) for n in ("day", "night")}
    maps = mapsets.region_set(split, stores, "train")
    model = checkpoints.load_model(tmp_path / "run" / checkpoints.LAST, maps.shape)
    saved = cae_whiten.code_whitening(model, maps, tmp_path / "run")
    direct = pca.fit_pca(maps, model.dim, transform=lambda m: model.describe(torch.from_numpy(m).float()).numpy())
    assert np.array_equal(np.asarray(saved.components), direct.components) and np.array_equal(saved.mean, direct.mean)
    assert (tmp_path / "run" / checkpoints.WHITENING).is_file()
    monkeypatch.setattr(cae_whiten, "fit_pca", lambda *a, **k: pytest.fail("refitted a whitening made from the same weights and maps"))
    again = cae_whiten.code_whitening(model, maps, tmp_path / "run")
    assert np.array_equal(np.asarray(again.components), direct.components)
    monkeypatch.undo()
    _run(tmp_path, "run", _params(epochs=2))  # the weights change: the record no longer matches, so it is refitted
    fitted = []
    real_fit = pca.fit_pca
    monkeypatch.setattr(cae_whiten, "fit_pca", lambda *a, **k: fitted.append(1) or real_fit(*a, **k))
    cae_whiten.code_whitening(checkpoints.load_model(tmp_path / "run" / checkpoints.LAST, maps.shape), maps, tmp_path / "run")
    assert fitted == [1]
