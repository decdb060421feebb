"""`caevpr describe | match | info` on a small model folder made here (random backbone weights, a tiny CAE).

That the descriptors equal the evaluation stage's, and `match` gives the report's Recall@N, is checked on a
real pipeline run in test_pipeline.py."""
from __future__ import annotations

import json
import os
import subprocess
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from caevpr.cli import commands
from caevpr.release import modelcard
from caevpr.release import descriptor_files
from caevpr.release import describer
from conftest import smooth_rgb, tiny_model

@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return tiny_model(tmp_path_factory.mktemp("models"))


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(0)
    for sub, n in (("db", 5), ("q", 3)):
        (root / sub).mkdir()
        for i in range(n):
            cv2.imwrite(str(root / sub / f"img{i + 1}.png"), smooth_rgb(rng, 120, 160)[:, :, ::-1])
    return root


def _run(capsys, *args) -> tuple[int, str, str]:
    code = commands.main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_describe_writes_npy_h5_and_faiss_that_read_back_alike(model, images, tmp_path, capsys):
    for ext in ("npy", "h5", "faiss"):
        code, out, err = _run(capsys, "describe", "--model", model, images / "db", "--out", tmp_path / f"db.{ext}")
        assert code == 0, err
        assert f"5 descriptors of {modelcard.read(model).dim} dimensions" in out
    npy = descriptor_files.load(tmp_path / "db.npy")
    assert npy.names == [f"img{i}.png" for i in range(1, 6)]  # natural order, relative to the common folder
    assert np.allclose(np.linalg.norm(npy.vectors, axis=1), 1, atol=1e-5)
    import h5py

    with h5py.File(tmp_path / "db.h5", "r") as fd:  # hloc: one group per image name, a global_descriptor in it
        assert sorted(fd) == npy.names
        assert np.array_equal(fd["img3.png"]["global_descriptor"][()], npy.vectors[2])
    assert np.allclose(descriptor_files.load(tmp_path / "db.faiss").vectors, npy.vectors)
    assert not list(tmp_path.glob(".*partial*"))  # the chunks are removed once the file is complete


def test_a_killed_describe_resumes_from_its_saved_chunks(model, images, tmp_path):
    d = describer.Describer(model)
    imgs = describer.gather([str(images / "db")])
    partial = tmp_path / ".out.partial"
    full = d.describe(imgs, partial, chunk=2)
    (partial / "chunk-000001.npy").unlink()  # as if killed while the second chunk was computed
    first = np.load(partial / "chunk-000000.npy")
    np.save(partial / "chunk-000000.npy", first * 0 + 7)  # a marker: a resumed run must not recompute it
    again = d.describe(imgs, partial, chunk=2)
    assert (again[:2] == 7).all() and np.allclose(again[2:], full[2:])
    assert np.allclose(d.describe(imgs[:4], partial, chunk=2), full[:4])  # other images: starts over


def test_describe_on_a_full_disk_says_so_in_one_line_and_the_rerun_resumes(model, images, tmp_path, capsys, monkeypatch):
    """numpy's short write (`OSError: 51200 requested and 23520 written`, no errno) injected at the third chunk:
    one line naming the folder, no traceback; the two finished chunks are kept and reused."""
    _run(capsys, "describe", "--model", model, images / "db", "--out", tmp_path / "clean.npy", "--chunk", 1)
    real, saved = np.save, []

    def short_at_the_third_chunk(fh, arr, *args, **kwargs):
        if len(saved) == 2:
            raise OSError("51200 requested and 23520 written")
        saved.append(1)
        real(fh, arr, *args, **kwargs)

    monkeypatch.setattr(describer.np, "save", short_at_the_third_chunk)
    out = tmp_path / "full" / "db.npy"
    code, _, err = _run(capsys, "describe", "--model", model, images / "db", "--out", out, "--chunk", 1)
    partial = out.with_name(".db.npy.partial")
    said = [line for line in err.splitlines() if line.startswith("caevpr describe:")]  # (the rest: the progress bar)
    assert code == 2 and len(said) == 1 and "Traceback" not in err, err
    assert said[0].startswith(f"caevpr describe: {partial}: disk full: writing chunk-000002.npy needed ")
    assert "free there" in said[0] and "rerun: it resumes" in said[0]
    assert sorted(f.name for f in partial.glob("chunk-*")) == ["chunk-000000.npy", "chunk-000001.npy"] and not out.exists()
    monkeypatch.setattr(describer.np, "save", real)
    assert _run(capsys, "describe", "--model", model, images / "db", "--out", out, "--chunk", 1)[0] == 0
    assert np.array_equal(np.load(out), np.load(tmp_path / "clean.npy"))


def test_describe_into_a_small_real_filesystem_stops_cleanly_and_resumes_when_it_grows(model, images, tmp_path, capsys):
    """The same on a real full disk: a 12 KB tmpfs (three pages: the identity file and two chunks)."""
    small = tmp_path / "small"
    small.mkdir()
    mount = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=12k", "tmpfs", str(small)], capture_output=True, text=True)
    if os.geteuid() != 0 or mount.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here (needs root and CAP_SYS_ADMIN): {mount.stderr.strip()}")
    try:
        out = small / "db.npy"
        code, _, err = _run(capsys, "describe", "--model", model, images / "db", "--out", out, "--chunk", 1)
        assert code == 2 and "disk full" in err and str(small) in err and "Traceback" not in err, err
        kept = sorted(f.name for f in (small / ".db.npy.partial").glob("chunk-*"))
        assert kept and not out.exists() and not list(small.rglob(".*tmp*"))
        subprocess.run(["mount", "-o", "remount,size=1m", str(small)], check=True)
        code, outp, err = _run(capsys, "describe", "--model", model, images / "db", "--out", out, "--chunk", 1)
        assert code == 0, err
        clean = tmp_path / "clean.npy"
        _run(capsys, "describe", "--model", model, images / "db", "--out", clean, "--chunk", 1)
        assert np.array_equal(np.load(out), np.load(clean))
    finally:
        subprocess.run(["umount", str(small)], capture_output=True)


def test_match_writes_hloc_pairs_and_refuses_descriptors_of_another_dimension(model, images, tmp_path, capsys):
    for sub in ("db", "q"):
        assert _run(capsys, "describe", "--model", model, images / sub, "--out", tmp_path / f"{sub}.npy")[0] == 0
    code, out, err = _run(capsys, "match", "--database", tmp_path / "db.npy", "--queries", tmp_path / "q.npy", "--top", 2,
                          "--out", tmp_path / "pairs.txt")
    assert code == 0, err
    pairs = [ln.split() for ln in (tmp_path / "pairs.txt").read_text().splitlines()]
    assert len(pairs) == 3 * 2 and {q for q, _ in pairs} == {"img1.png", "img2.png", "img3.png"}
    code, out, _ = _run(capsys, "match", "--database", tmp_path / "db.npy", "--queries", tmp_path / "q.npy", "--top", 1)
    assert len(out.splitlines()) == 3 and -1 <= float(out.split()[2]) <= 1
    np.save(tmp_path / "other.npy", np.ones((3, 7), np.float32))
    (tmp_path / "other.txt").write_text("a\nb\nc\n")
    code, _, err = _run(capsys, "match", "--database", tmp_path / "db.npy", "--queries", tmp_path / "other.npy")
    assert code == 2 and f"{tmp_path / 'other.npy'}: 7-d descriptors" in err and "db.npy holds 4-d" in err.replace(str(tmp_path) + "/", "")


def test_match_scores_vpr_bench_ground_truth_and_refuses_one_that_does_not_fit(model, images, tmp_path, capsys):
    """--truth: VPR-Bench's `[query index, [database indices]]` rows; the database as its own queries finds
    each image first, so the identity is all right and a shift by one all wrong."""
    assert _run(capsys, "describe", "--model", model, images / "db", "--out", tmp_path / "db.npy")[0] == 0
    for shift, r1 in ((0, "1.0000"), (1, "0.0000")):
        gt = np.empty((5, 2), dtype=object)
        for i in range(5):
            gt[i] = [i, [(i + shift) % 5, 7]]  # 7: beyond the database, as VPR-Bench pads its windows
        np.save(tmp_path / "gt.npy", gt, allow_pickle=True)
        code, _, err = _run(capsys, "match", "--database", tmp_path / "db.npy", "--queries", tmp_path / "db.npy",
                            "--top", 1, "--truth", tmp_path / "gt.npy")
        assert code == 0 and f"(5 queries): R@1 {r1}" in err, err
    np.save(tmp_path / "short.npy", gt[:3], allow_pickle=True)
    code, _, err = _run(capsys, "match", "--database", tmp_path / "db.npy", "--queries", tmp_path / "db.npy",
                        "--truth", tmp_path / "short.npy")
    assert code == 2 and "short.npy: no ground truth for 2 of the 5 queries" in err, err
    np.save(tmp_path / "flat.npy", np.arange(5))
    code, _, err = _run(capsys, "match", "--database", tmp_path / "db.npy", "--queries", tmp_path / "db.npy",
                        "--truth", tmp_path / "flat.npy")
    assert code == 2 and "flat.npy: not VPR-Bench ground truth" in err, err


def test_bad_input_stops_with_a_message_naming_it(model, images, tmp_path, capsys):
    code, _, err = _run(capsys, "describe", "--model", tmp_path / "nope", images / "db", "--out", tmp_path / "x.npy")
    assert code == 2 and f"{tmp_path / 'nope'}: no such model folder" in err
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\nnot an image")
    code, _, err = _run(capsys, "describe", "--model", model, broken, "--out", tmp_path / "x.npy")
    assert code == 2 and f"{broken / 'bad.png'}: cannot decode image" in err
    assert not (tmp_path / "x.npy").exists()
    code, _, err = _run(capsys, "describe", "--model", model, images / "db", "--out", tmp_path / "x.csv")
    assert code == 2 and "x.csv: unknown descriptor file type" in err
    code, _, err = _run(capsys, "describe", "--model", model, tmp_path / "missing.png", "--out", tmp_path / "x.npy")
    assert code == 2 and "missing.png: no such image, folder, list file or pattern" in err
    code, _, err = _run(capsys, "match", "--database", tmp_path / "none.h5", "--queries", tmp_path / "none.h5")
    assert code == 2 and "none.h5: no such descriptor file" in err


def test_describe_refuses_a_model_whose_backbone_weights_it_cannot_find(model, images, tmp_path, capsys):
    other = tmp_path / "other_model"
    other.mkdir()
    (other / "last.pt").write_bytes((model / "last.pt").read_bytes())
    card = modelcard.read(model)
    modelcard.write(other, replace(card, weights_identity="random:seed=5"))
    code, _, err = _run(capsys, "describe", "--model", other, images / "db", "--out", tmp_path / "x.npy")
    assert code == 2 and "made with weights random:seed=5" in err and "gives random:seed=0" in err
    modelcard.write(other, replace(card, weights=str(tmp_path / "vgg16_weights.pth")))
    code, _, err = _run(capsys, "describe", "--model", other, images / "db", "--out", tmp_path / "x.npy")
    assert code == 2 and "vgg16_weights.pth" in err and "cannot be loaded here" in err and "--weights" in err


def test_info_shows_the_card_and_the_saved_test_metrics(model, tmp_path, capsys):
    pair = tmp_path / "eval/a__b"
    pair.mkdir(parents=True)
    method = modelcard.read(model).method
    (pair / "metrics.json").write_text(json.dumps({"label": "dbA vs. qB", "methods": {
        method: {"R@1": 0.5, "R@1 low": 0.4, "R@1 high": 0.6, "AP": 0.25, "label": "x"}}}))
    code, out, _ = _run(capsys, "info", "--model", model, "--eval", tmp_path / "eval")
    shown = json.loads(out)
    assert code == 0 and shown["backbone"] == "efficientnet_lite0" and shown["dim"] == modelcard.read(model).dim
    assert shown["test"] == {"dbA vs. qB": {"R@1": 0.5, "R@1 low": 0.4, "R@1 high": 0.6, "AP": 0.25}}
    code, out, _ = _run(capsys, "info", "--model", model, "--eval", tmp_path / "none")
    assert "no saved evaluation of cae efficientnet_lite0 4-4-4_c1_s43" in json.loads(out)["test"]
