"""Shared fixtures: the repository root, the real data beside it, and a RobotCar-layout writer."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np
import pytest
import torch
import yaml

from caevpr.datasets.images import mosaic_gbrg
from caevpr.datasets.robotcar import IMAGE_DIR, INS_FILE, write_ins

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
SHARED_WEIGHTS = ROOT.parent / "shared" / "weights"


# The test modules that build long miniature runs (`dvc repro` in a temporary clone), longest first as measured
# in a fresh clone's suite (docs/benchmarks.md, "The test suite"). With two pytest-xdist workers (pyproject.toml)
# each module runs in one worker, in the order collected: these go first, so that no long module starts when
# the other worker is nearly done.
LONGEST_FIRST = ("test_real_config.py", "test_paper_config.py", "test_pipeline.py", "test_real_nordland.py",
                 "test_reliability.py", "test_degrade.py")


THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")  # read by subprocesses at start


def share_cores_between_workers() -> None:
    """Give each pytest-xdist worker its share of the cores (two workers on two cores: one thread each).

    torch and OpenMP would otherwise start as many threads as there are cores in every worker, and in every
    `dvc repro` a worker runs (they inherit the environment), so two workers would run four threads on two
    cores (docs/benchmarks.md, "Oversubscription"; bench/threads.sh). A thread count the caller set is kept.
    """
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers <= 1:
        return
    threads = str(max(1, (os.cpu_count() or 1) // workers))
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, threads)
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


share_cores_between_workers()


# The suite's peak disk in pytest's folders (the miniatures' copied repositories, their outputs and DVC caches):
# 2661 MB, sampled every 5 s in the CI check of 580b420 (docs/benchmarks.md, "The test suite"), rounded up.
# bench/suite.sh prints it for two commits. CAEVPR_TEST_NEED_MB overrides it.
NEED_MB = 3000


def pytest_sessionstart(session: pytest.Session) -> None:
    """Stop at once, in one line, on a disk without room for the suite's peak: a full disk otherwise surfaces
    minutes in as a stage's write error in whichever miniatures are running (CI at 024f4f6: 11 errors)."""
    if hasattr(session.config, "workerinput"):  # a pytest-xdist worker: the controller has checked
        return
    import tempfile

    from caevpr.run.atomic import free_bytes

    folder = Path(session.config.option.basetemp or tempfile.gettempdir())
    need = int(os.environ.get("CAEVPR_TEST_NEED_MB", NEED_MB))
    free = free_bytes(folder) // 2**20
    if free < need:
        pytest.exit(f"{folder.absolute()} has {free} MB free; the test suite needs about {need} MB there at its peak "
                    "(docs/benchmarks.md#the-test-suite). Free some space, or point pytest elsewhere with --basetemp",
                    returncode=1)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Run the modules of LONGEST_FIRST first, in that order; the others after them as collected."""
    def rank(item: pytest.Item) -> int:
        name = item.path.name
        return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)
    items.sort(key=rank)  # stable: a module's tests keep their order


def shared(path: str, under: Path = SHARED_DATA) -> Path:
    """A path under ../shared/data (or `under`), or skip the test with the reason when it is absent."""
    p = under / path
    if not p.exists():
        pytest.skip(f"real data not found at {p} (tests read ../shared/{under.name} beside the repository in place)")
    return p


def shared_weights(path: str) -> Path:
    """A path under ../shared/weights (the real AlexNet release), or skip the test saying so."""
    return shared(path, SHARED_WEIGHTS)


def nordland_subset(dst: Path, frames, seasons=("summer", "winter")) -> Path:
    """A Nordland folder of symbolic links to some frames of ../shared/data/nordland_trimmed (read in place)."""
    source = shared("nordland_trimmed")
    for season in seasons:
        (dst / season).mkdir(parents=True)
        for n in frames:
            (dst / season / f"images-{n:05d}.png").symlink_to(source / season / f"images-{n:05d}.png")
    return dst


def smooth_rgb(rng: np.random.Generator, h: int = 48, w: int = 64) -> np.ndarray:
    """A smooth random RGB image (demosaicing is accurate on smooth content)."""
    small = rng.integers(0, 256, (h // 8, w // 8, 3)).astype(np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def write_sdk_run(root: Path, name: str, n: int = 5, seed: int = 0, gps_margin_us: int = 1_000_000,
                  t0: int = 1_418_131_262_000_000, step_us: int = 250_000):
    """Write a tiny run in the exact RobotCar SDK layout: Bayer GBRG PNGs named by timestamp + gps/ins.csv.

    Returns (timestamps, rgb images, ins timestamps, easting, northing). The vehicle drives east at 4 m/s.
    """
    rng = np.random.default_rng(seed)
    run = root / name
    (run / IMAGE_DIR).mkdir(parents=True)
    ts = t0 + step_us * np.arange(n, dtype=np.int64)
    images = []
    for t in ts:
        rgb = smooth_rgb(rng)
        cv2.imwrite(str(run / IMAGE_DIR / f"{t}.png"), mosaic_gbrg(rgb))
        images.append(rgb)
    ins_t = np.arange(ts[0] - gps_margin_us, ts[-1] + gps_margin_us + 1, 100_000, dtype=np.int64)
    east = 620_000.0 + 4.0 * (ins_t - t0) * 1e-6
    north = np.full(len(ins_t), 5_735_000.0)
    write_ins(run / INS_FILE, ins_t, east, north)
    return ts, images, ins_t, east, north


def tiny_model(root: Path) -> Path:
    """A complete model folder `root/efficientnet_lite0_4-4-4_c1_s43` (card and last.pt): a random
    EfficientNet-Lite0 at 256x192 and a tiny random CAE, for the command-line tools."""
    from caevpr.release import modelcard
    from caevpr.models.cae import CAE, CAEConfig

    shape = (112, 16, 12)  # EfficientNet-Lite0's map at 256x192
    folder = root / "efficientnet_lite0_4-4-4_c1_s43"
    folder.mkdir()
    torch.manual_seed(0)
    cae = CAE(CAEConfig(shape, 4, 4, 4, "c1"))
    torch.save({"config": {"d1": 4, "d2": 4, "d3": 4, "variant": "c1"}, "epoch": 1, "model": cae.state_dict()}, folder / "last.pt")
    modelcard.write(folder, modelcard.ModelCard(
        config=folder.name, backbone="efficientnet_lite0", weights="random", weights_identity="random:seed=0",
        preprocess="inception", height=256, width=192, precision="fp32", image_format="rgb", in_shape=shape, d1=4,
        d2=4, d3=4, variant="c1", seed=43, dim=cae.dim, epochs=1, training={"maps": 0}, validation={}, commit="test"))
    return folder


def dvc(cwd: Path, *args: str) -> str:
    """Run `dvc <args>` in `cwd` with this interpreter's environment; fail the test with the ends of its
    output and error log on error (the error's own line is last; a whole log gets cut off before it)."""
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    out = subprocess.run([sys.executable, "-m", "dvc", *args], cwd=cwd, env=env, capture_output=True, text=True)
    assert out.returncode == 0, (f"dvc {' '.join(args)} failed (exit {out.returncode}).\n"
                                 f"end of its output:\n{out.stdout[-2000:]}\nend of its error log:\n{out.stderr[-6000:]}")
    return out.stdout + out.stderr


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Iterator[Callable[[str], Path]]:
    """`scratch(name)`: a fresh folder for a module's copied repositories and worlds, removed once the
    module is done. Kept all together, the suite's worlds outgrew a CI machine's disk (its last run failed
    with every later test's setup); a failing test's log is in its report, not in the folder."""
    made: list[Path] = []

    def mktemp(name: str) -> Path:
        made.append(tmp_path_factory.mktemp(name))
        return made[-1]

    yield mktemp
    for path in made:
        shutil.rmtree(path, ignore_errors=True)


def copy_repo(dst: Path, edit: Callable[[dict], None], params_file: str = "params.yaml") -> Path:
    """Copy the repository's tracked and untracked-unignored files (no results, no committed long runs'
    checkpoints) into `dst` as a fresh git repository, with `params_file` (edited by `edit`) as its
    params.yaml, committed (dvc exp run needs it)."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    for f in files:
        if f.startswith(("reports/", "runs/")) or f == "dvc.lock" or not (ROOT / f).is_file():
            continue
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)
    subprocess.run(["git", "init", "-q"], cwd=dst, check=True)
    p = yaml.safe_load((ROOT / params_file).read_text())
    edit(p)
    (dst / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    git = ["git", "-c", "user.name=test", "-c", "user.email=test@example.com"]
    subprocess.run([*git, "add", "-A"], cwd=dst, check=True)
    subprocess.run([*git, "commit", "-q", "-m", "test copy"], cwd=dst, check=True)
    return dst
