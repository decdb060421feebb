"""Reliability end to end: the user's dataset is never touched, two forced runs give byte-identical metrics,
and an evaluation killed at a random point publishes nothing half-written and reruns to the same outputs.

A tiny Nordland-layout dataset (two seasons of 48 frame-numbered images) is written into a temporary
folder, made read-only, and read by `dvc repro` in a temporary copy of the repository."""
import hashlib
import json
import os
import random
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import copy_repo, dvc, smooth_rgb

pytestmark = pytest.mark.pipeline

PAIR = "summer__winter"


def tree_hash(root: Path) -> str:
    """Hash of every file's path, mode and bytes under `root` (symlinks followed)."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        h.update(str(p.relative_to(root)).encode())
        h.update(oct(p.stat().st_mode).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


def _dataset(root: Path) -> Path:
    rng = np.random.default_rng(5)
    places = [smooth_rgb(rng, 32, 64) for _ in range(48)]
    for k, season in enumerate(("summer", "winter")):
        (root / season).mkdir(parents=True)
        for i, place in enumerate(places):
            img = np.clip(place.astype(int) + rng.integers(-25, 25, place.shape) + 40 * k, 0, 255).astype(np.uint8)
            cv2.imwrite(str(root / season / f"images-{10 * (i + 1):05d}.png"), img[:, :, 0])  # grayscale, as Nordland
    for p in [*root.rglob("*"), root]:
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    return root


@pytest.fixture(scope="module")
def world(scratch):
    data = _dataset(scratch("dataset") / "nordland")
    before = tree_hash(data)

    def tiny(p):
        p["data"]["root"] = str(data)
        p["split"]["frame_gap"] = 2
        p["features"].update(height=256, width=320, batch_size=8)
        p["train"].update(d1=[8], d2=[8], d3=[4], epochs=2, batch_size=16, eval_every=1)
        p["evaluate"].update(pca_dims=[16], pooling=["gem"])

    repo = copy_repo(scratch("repo"), tiny, "configs/nordland.yaml")
    dvc(repo, "repro", "report")
    first = {p.name: p.read_bytes() for p in (repo / "reports/metrics").glob("*.json")}
    return repo, data, before, first


def test_a_read_only_dataset_is_read_and_left_unchanged(world):
    repo, data, before, _ = world
    assert (repo / f"reports/eval/{PAIR}/metrics.json").is_file()
    assert not os.access(data / "summer", os.W_OK) or os.geteuid() == 0  # read-only (root may write anyway)
    assert tree_hash(data) == before  # not a byte, name or mode changed


def test_two_forced_runs_give_byte_identical_metrics_and_record_versions_and_device(world):
    repo, _, _, first = world
    dvc(repo, "repro", "--force", "report")
    second = {p.name: p.read_bytes() for p in (repo / "reports/metrics").glob("*.json")}
    # configs/nordland.yaml's two Nordland pairs: the paper's protocol (summer@region) and RobotCar's
    assert set(first) == {f"eval_summer@region__{PAIR.split('__')[1]}.json", f"eval_{PAIR}.json",
                          "train_efficientnet_lite0_8-8-4_c1_s43.json"} == set(second)
    for name in first:
        assert first[name] == second[name], f"{name} differs between two forced runs"
    prov = json.loads((repo / "reports/provenance/03_train_efficientnet_lite0_8-8-4_c1_s43.json").read_text())
    assert prov["packages"]["torch"] and prov["cpu"] and "cuda device" in prov
    assert prov["isa"].split(", ")[0] in ("AMX", "AVX512-BF16", "no native bf16")  # CPUs of one model name differ here
    head = subprocess.run(["git", "log", "-1", "--format=%h"], cwd=repo, capture_output=True, text=True).stdout.strip()
    assert prov["commit"] == head and isinstance(prov["local changes"], list)  # the test copy's commit
    lock = (repo / "dvc.lock").read_text()
    assert "reports/provenance/02_features.json" in lock and "reports/provenance/05_evaluate_summer__winter.json" in lock


def test_an_evaluation_killed_at_a_random_point_publishes_nothing_and_reruns_the_same(world):
    repo, _, _, first = world
    out = repo / "reports/eval" / PAIR
    complete = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    cmd = [sys.executable, "-m", "caevpr.run.notebook", "notebooks/05_evaluate.ipynb", "--suffix", f"_{PAIR}",
           "-p", "database", "summer", "-p", "query", "winter"]
    for delay in (random.Random(1).uniform(2.0, 8.0), 0.5):
        proc = subprocess.Popen(cmd, cwd=repo, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        time.sleep(delay)
        os.killpg(proc.pid, signal.SIGKILL)  # the runner and its notebook kernel
        proc.wait()
        now = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
        assert now == complete, "a killed evaluation changed the published results"
    log = dvc(repo, "repro", "report")
    assert "Running stage 'evaluate@0'" in log or "up to date" in log
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == complete
    assert (repo / f"reports/metrics/eval_{PAIR}.json").read_bytes() == first[f"eval_{PAIR}.json"]


def test_a_stage_notebook_stopped_by_a_full_disk_ends_with_its_one_line(tmp_path):
    """caevpr.run.notebook prints a DiskFull raised in a stage notebook as one line (no cell traceback), exits 1
    and publishes no rendered report."""
    import nbformat

    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "caevpr", "display_name": "caevpr", "language": "python"}})
    nb.cells = [nbformat.v4.new_code_cell("x = 1", metadata={"tags": ["parameters"]}),
                # as every stage notebook starts (it also quiets the kernel's shutdown interrupt, which a loaded
                # machine can otherwise log on stderr: "[IPKernelApp] ERROR | KeyboardInterrupt caught in kernel")
                nbformat.v4.new_code_cell("from caevpr.run.notebook import setup\nsetup()"),
                nbformat.v4.new_code_cell("from caevpr.run.atomic import DiskFull\n"
                                          "raise DiskFull('data/models/x: disk full: writing state.pt needed 24.5 MB, 0 B free there.')")]
    nbformat.write(nb, tmp_path / "stage.ipynb")
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")  # setup() works from the repository root
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    out = subprocess.run([sys.executable, "-m", "caevpr.run.notebook", "stage.ipynb", "--out-dir", "reports"], cwd=tmp_path,
                         env=env, capture_output=True, text=True)
    assert out.returncode == 1, out.stderr
    assert out.stderr.strip().splitlines() == [
        "stage.ipynb: data/models/x: disk full: writing state.pt needed 24.5 MB, 0 B free there."]
    assert not (tmp_path / "reports/stage.ipynb").exists() and (tmp_path / "reports/stage.failed.ipynb").exists()
