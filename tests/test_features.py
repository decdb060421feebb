"""The feature store: contents, stale-store detection, resuming after SIGKILL or a full disk, and the bf16 fast path."""
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from skimage import data as skdata

from caevpr.models import backbones as B
from caevpr.store import extract
from caevpr.store import features
from caevpr.run import machine
from caevpr.run.atomic import DiskFull, size
from conftest import ROOT, smooth_rgb

H, W = 64, 96


def _images(folder: Path, n: int, seed: int = 0) -> list[str]:
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = folder / f"{i:04d}.png"
        cv2.imwrite(str(p), smooth_rgb(rng, 72, 96)[:, :, ::-1])
        paths.append(str(p))
    return paths


@pytest.fixture(scope="module")
def lite0():
    return B.load_backbone("efficientnet_lite0")


def test_store_holds_each_images_map_and_says_what_it_is(tmp_path, lite0):
    images = _images(tmp_path / "img", 7)
    store = extract.extract(lite0, images, tmp_path / "store", height=H, width=W, batch_size=3, workers=0, fast=False)
    assert store.shape == (7, 112, 4, 6) and store.images == images
    assert store.maps.dtype == np.float16
    idx = store.index
    assert (idx["backbone"], idx["weights"], idx["preprocess"], idx["precision"]) == (
        "efficientnet_lite0", lite0.weights, "inception", "fp32")
    # the stored maps are the backbone's output for those images (the same batch: 3, 4, 5)
    batch = torch.stack([extract.BackboneInputs(images, "rgb", H, W)[i][1] for i in (3, 4, 5)])
    direct = extract.compute_maps(lite0, batch, torch.device("cpu"), "fp32")
    np.testing.assert_array_equal(store.read([3, 4, 5]), direct)
    # random-access reads equal the memory map; rows are found by path
    rows = store.rows([images[5], images[1], images[2]])
    np.testing.assert_array_equal(rows, [5, 1, 2])
    np.testing.assert_array_equal(store.read(rows), store.maps[[5, 1, 2]])
    with pytest.raises(KeyError, match="not in the store"):
        store.rows(["elsewhere.png"])
    # a block of columns of the flattened maps, as the PCA reads them, for rows in any order
    flat = store.maps.reshape(7, -1)
    for a, b in ((0, flat.shape[1]), (5, 12), (100, 2688)):
        np.testing.assert_array_equal(store.read_columns(np.array([6, 0, 3]), a, b), flat[[6, 0, 3], a:b])
    assert not (tmp_path / ".store.partial").exists()


def test_a_stale_store_is_never_used(tmp_path, lite0):
    images = _images(tmp_path / "img", 5)
    first = extract.extract(lite0, images[:4], tmp_path / "store", height=H, width=W, batch_size=2, workers=0, fast=False)
    with pytest.raises(features.StaleStoreError, match="images"):
        features.open_store(first.path, {**first.index, "images": images})
    with pytest.raises(features.StaleStoreError, match="weights"):
        features.open_store(first.path, {**first.index, "weights": "random:seed=0"})
    # a fast-path store made with other layers kept in fp32 holds other maps
    assert features.identity(lite0, images, "rgb", (112, 4, 6), H, W, "bf16-autocast")["fp32_steps"] == lite0.trunk.fp32_steps > 0
    assert first.index["fp32_steps"] == 0
    with pytest.raises(features.StaleStoreError, match="fp32_steps"):
        features.open_store(first.path, {**first.index, "fp32_steps": lite0.trunk.fp32_steps})
    # asked for other images at the same place, the store is rebuilt rather than reused
    second = extract.extract(lite0, images, tmp_path / "store", height=H, width=W, batch_size=2, workers=0, fast=False)
    assert len(second) == 5
    np.testing.assert_array_equal(second.read(np.arange(4)), first.read(np.arange(4)))


SLOW_RUN = """
import sys, time, torch
from caevpr.models import backbones as B
from caevpr.store import extract

class Slow(torch.nn.Module):  # the same computation, slowed so that the kill lands mid-way
    def __init__(self, trunk):
        super().__init__(); self.inner = trunk
    def forward(self, x, low_precision=None):
        time.sleep(0.4)
        return self.inner(x, low_precision)

bb = B.load_backbone("efficientnet_lite0")
bb = B.Backbone(bb.name, Slow(bb.trunk), bb.preprocess, bb.weights)
images = sys.argv[2:]
extract.extract(bb, images, sys.argv[1], height=64, width=96, batch_size=2, workers=1, fast=False)
"""


def _finish_counting(backbone, images, target, workers):
    """Complete the store at `target` in this process; return it and the batch sizes the backbone computed."""
    calls = []
    original = backbone.trunk.forward
    backbone.trunk.forward = lambda x, low=None: calls.append(len(x)) or original(x, low)
    try:
        store = extract.extract(backbone, images, target, height=H, width=W, batch_size=2, workers=workers, fast=False)
    finally:
        del backbone.trunk.forward
    return store, calls


def _same_bytes_as_one_run(store, backbone, images, tmp_path, workers) -> bool:
    whole = extract.extract(backbone, images, tmp_path / "whole" / "trav", height=H, width=W, batch_size=2, workers=workers, fast=False)
    return (store.path / features.MAPS).read_bytes() == (whole.path / features.MAPS).read_bytes()


def test_killed_extraction_resumes_and_gives_the_same_bytes(tmp_path, lite0):
    images = _images(tmp_path / "img", 20)
    target = tmp_path / "killed" / "trav"
    partial = target.with_name(".trav.partial")
    proc = subprocess.Popen([sys.executable, "-c", SLOW_RUN, str(target), *images], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    done = 0
    while time.time() < deadline and proc.poll() is None:
        try:
            done = int(np.load(partial / features.DONE).sum())
        except (FileNotFoundError, ValueError, EOFError, OSError):
            done = 0
        if done >= 3:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 3 <= done < 10, f"the kill did not land mid-way ({done} of 10 batches done)"
    assert not target.exists(), "an incomplete store was published"
    done = int(np.load(partial / features.DONE).sum())

    resumed, calls = _finish_counting(lite0, images, target, workers=1)
    assert sum(calls) == 20 - 2 * done  # only the missing images were computed
    assert _same_bytes_as_one_run(resumed, lite0, images, tmp_path, workers=1)
    assert not partial.exists()
    assert json.loads((resumed.path / features.INDEX).read_text())["images"] == images


@pytest.mark.skipif(not machine.bf16_supported(), reason="this CPU has no native bfloat16 (AVX512-BF16/AMX)")
@pytest.mark.parametrize("name, weights, max_relative_l2", [
    # Lite0 with its stage at 120x160 in bf16 too (fp32_steps=3) was 2.1-3.3% off on these photos, and 7-8% on
    # Nordland, where that moved the raw map's Recall@1 by 0.016 (docs/benchmarks.md, "Retrieval with fast-path maps")
    ("efficientnet_lite0", B.IMAGENET, 0.02), ("vgg16", B.RANDOM, None), ("alexnet", B.RANDOM, None)])
def test_bf16_fast_path_agrees_with_fp32(name, weights, max_relative_l2):
    photos = [skdata.chelsea(), skdata.astronaut(), skdata.coffee(), skdata.rocket()]
    x = torch.stack([torch.from_numpy(cv2.resize(p, (320, 240), interpolation=cv2.INTER_AREA)).permute(2, 0, 1) for p in photos])
    bb = B.load_backbone(name, weights)
    exact = extract.compute_maps(bb, x, torch.device("cpu"), "fp32").reshape(len(x), -1).astype(np.float64)
    fast = extract.compute_maps(bb, x, torch.device("cpu"), "bf16-autocast").reshape(len(x), -1).astype(np.float64)
    cosine = (exact * fast).sum(1) / np.linalg.norm(exact, axis=1) / np.linalg.norm(fast, axis=1)
    assert cosine.min() > 0.999, cosine
    if max_relative_l2 is not None:
        relative = np.linalg.norm(exact - fast, axis=1) / np.linalg.norm(exact, axis=1)
        assert relative.max() < max_relative_l2, relative


def test_compiled_backbone_gives_the_eager_maps_and_says_so(tmp_path, lite0, monkeypatch):
    """features.compile: the fp32 CPU path through torch.compile, one image at a time; the maps equal eager
    fp32 up to float16 rounding, the store records it (an eager store is stale for it), and without a C++
    compiler it stops with what to do."""
    cpu = torch.device("cpu")
    assert extract.compiles(True, "fp32", cpu) and not extract.compiles(True, "bf16-autocast", cpu)
    assert not extract.compiles(True, "fp32", torch.device("cuda")) and not extract.compiles(False, "fp32", cpu)
    images = _images(tmp_path / "img", 5)
    store = extract.extract(lite0, images, tmp_path / "store", height=H, width=W, batch_size=2, workers=0, fast=False, compile=True)
    assert store.index["compiled"] is True
    batch = torch.stack([extract.BackboneInputs(images, "rgb", H, W)[i][1] for i in range(5)])
    eager = extract.compute_maps(lite0, batch, cpu, "fp32").astype(np.float64)
    got = store.read(np.arange(5)).astype(np.float64)
    assert np.linalg.norm(got - eager) / np.linalg.norm(eager) < 1e-3  # float16 rounding: ~1e-4
    assert not np.array_equal(got, extract.compute_maps(lite0, batch * 0, cpu, "fp32", compile=True))
    with pytest.raises(features.StaleStoreError, match="compiled"):
        features.open_store(store.path, {**store.index, "compiled": False})
    extract._COMPILED.clear()
    from torch._inductor import config

    monkeypatch.setattr(config.cpp, "cxx", (None, "no-such-g++"))  # what torch searches when $CXX names none there
    with pytest.raises(RuntimeError, match="features.compile: false"):
        extract.compute_maps(lite0, batch[:1], cpu, "fp32", compile=True)


def test_prune_keeps_only_the_current_stores(tmp_path):
    for d in ("a-8x8/t1", "a-8x8/t2", "b-8x8/t1", "a-8x8/.t3.partial"):
        (tmp_path / d).mkdir(parents=True)
    removed = features.prune(tmp_path, [tmp_path / "a-8x8/t1"])
    assert sorted(p.relative_to(tmp_path).as_posix() for p in removed) == ["a-8x8/.t3.partial", "a-8x8/t2", "b-8x8/t1"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-8x8"]


def test_jittered_copies_differ_from_the_images_and_repeat_exactly(tmp_path, lite0):
    images = _images(tmp_path / "img", 4)
    kw = dict(height=H, width=W, batch_size=2, workers=1, fast=False)
    plain = extract.extract(lite0, images, tmp_path / "plain", **kw)
    one = extract.extract(lite0, images, tmp_path / "j1", jitter=1, **kw)
    again = extract.extract(lite0, images, tmp_path / "j1_again", jitter=1, **kw)
    two = extract.extract(lite0, images, tmp_path / "j2", jitter=2, **kw)
    assert one.index["jitter"] == 1 and plain.index["jitter"] == 0
    assert (one.path / features.MAPS).read_bytes() == (again.path / features.MAPS).read_bytes()
    assert not np.array_equal(one.read(np.arange(4)), plain.read(np.arange(4)))
    assert not np.array_equal(one.read(np.arange(4)), two.read(np.arange(4)))
    with pytest.raises(features.StaleStoreError, match="jitter"):
        features.open_store(one.path, plain.index)


PART_RUN = """
import sys
from caevpr.models import backbones as B
from caevpr.store import extract
bb = B.load_backbone("efficientnet_lite0")
i, n = map(int, sys.argv[2].split("/"))
assert extract.extract(bb, sys.argv[3:], sys.argv[1], height=64, width=96, batch_size=2, workers=0, fast=False, part=(i, n)) is None
"""


def test_store_filled_by_two_processes_by_image_range_equals_one_run(tmp_path, lite0):
    images = _images(tmp_path / "img", 11)
    target = tmp_path / "parts" / "trav"
    procs = [subprocess.Popen([sys.executable, "-c", PART_RUN, str(target), f"{i}/2", *images], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert not target.exists()  # parts publish nothing
    joined, calls = _finish_counting(lite0, images, target, workers=0)
    assert calls == []  # the two parts covered every batch
    assert _same_bytes_as_one_run(joined, lite0, images, tmp_path, workers=0)
    assert sorted(p.name for p in joined.path.iterdir()) == [features.INDEX, features.MAPS]


def test_a_full_disk_stops_the_store_with_one_line_and_the_rerun_completes_it(tmp_path, lite0, monkeypatch):
    """ENOSPC injected in the third batch's write, after part of its bytes: one line naming the folder, what the
    store still needed and what is free; nothing published; the rerun computes only the missing batches."""
    images = _images(tmp_path / "img", 8)
    target = tmp_path / "full" / "trav"
    real, written = extract._write_batch, []

    def full_at_the_third_batch(fh, at, maps):
        if len(written) == 2:
            fh.seek(at)
            fh.write(maps.tobytes()[:100])
            raise OSError(errno.ENOSPC, "No space left on device")
        written.append(at)
        real(fh, at, maps)

    monkeypatch.setattr(extract, "_write_batch", full_at_the_third_batch)
    with pytest.raises(DiskFull) as err:
        extract.extract(lite0, images, target, height=H, width=W, batch_size=2, workers=0, fast=False)
    row_bytes = 112 * 4 * 6 * 2  # the map of one image, float16
    message = str(err.value)
    assert message.startswith(f"{target.parent}: disk full: the 8-image store trav needed {size(4 * row_bytes)}, ")
    assert " free there. " in message and "rerun: it resumes where it stopped" in message and "\n" not in message
    assert not target.exists()
    monkeypatch.setattr(extract, "_write_batch", lambda fh, at, maps: (written.append(at), real(fh, at, maps)))
    store = extract.extract(lite0, images, target, height=H, width=W, batch_size=2, workers=0, fast=False)
    assert len(written) == 4  # two before the fault, the other two after it
    assert _same_bytes_as_one_run(store, lite0, images, tmp_path, workers=0)
