"""Filling a feature store: images decoded, degraded or colour-jittered and resized as the backbone takes them
(`BackboneInputs`), their maps computed in a fixed batch order (bf16 or compiled where it pays) and written
to a `.partial` store with the finished batches recorded, so a killed run resumes and gives the same bytes."""
from __future__ import annotations

import fcntl
import json
import logging
import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from ..datasets.images import read_image
from ..datasets.traversal import Degradation
from ..models.backbones import Backbone
from ..run.atomic import atomic_write, space_for
from ..run.machine import bf16_supported
from ..run.progress import progress
from .features import (
    DONE,
    DTYPE,
    INDEX,
    MAPS,
    FeatureStore,
    StaleStoreError,
    create_npy,
    data_offset,
    identity,
    open_store,
)


def choose_device(device: str = "auto") -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("features.device = cuda, but no CUDA device is visible; use auto or cpu")
    return torch.device(device)


def precision(fast: bool, device: torch.device) -> str:
    """`bf16-autocast` for the fast path where the hardware has bf16, else `fp32`."""
    if fast and (device.type == "cuda" or bf16_supported()):
        return "bf16-autocast"
    return "fp32"


def color_jitter(rgb: torch.Tensor, copy: int, i: int) -> torch.Tensor:
    """The authors' training augmentation, ColorJitter(0.7, 0.7, 0.7, 0.5) before the resize, drawn from a
    seed fixed by (copy, image index) so a copy is the same in every run and in every worker."""
    from torchvision.transforms import v2

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(1_000_003 * copy + i)
        return v2.ColorJitter(brightness=0.7, contrast=0.7, saturation=0.7, hue=0.5)(rgb)


class BackboneInputs(Dataset):
    """Decode and resize one image (in a DataLoader worker): (index, uint8 (3, H, W) RGB tensor)."""

    def __init__(self, images: Sequence[str], image_format: str, height: int, width: int, jitter: int = 0,
                 degrade: Degradation | None = None):
        self.images, self.image_format, self.size = list(images), image_format, [height, width]
        self.jitter, self.degrade = jitter, degrade
        # imported here, in the process that starts the DataLoader's workers (they inherit it), not with this
        # module: the stages that only read stores would spend 1.5 s on it
        from torchvision.transforms.v2 import functional as TF

        self.resize = TF.resize

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i: int):
        rgb = torch.from_numpy(read_image(self.images[i], self.image_format, self.degrade)).permute(2, 0, 1)
        if self.jitter:
            rgb = color_jitter(rgb, self.jitter, i)
        if list(rgb.shape[1:]) != self.size:
            rgb = self.resize(rgb, self.size, antialias=True)
        return i, rgb


_COMPILED: dict[int, object] = {}  # id(trunk) -> its compiled backbone, made once per process


def compiles(compile: bool, prec: str, device: torch.device) -> bool:
    """Whether `features.compile` applies: to the fp32 path on the CPU only (the bf16 path and CUDA run eagerly)."""
    return compile and prec == "fp32" and device.type == "cpu"


def compiled(backbone: Backbone):
    """The backbone compiled by torch.compile with freezing (inductor folds BatchNorm into the convolutions and
    fuses the activations): EfficientNet-Lite0 runs about 5x faster on a 2-core CPU (bench/features.py). The first
    call compiles for ~20-45 s; inductor needs a C++ compiler."""
    key = id(backbone.trunk)
    if key not in _COMPILED:
        from torch._inductor import config, cpp_builder, exc

        try:
            cpp_builder.get_cpp_compiler()  # runs `<compiler> --version` for each of config.cpp.cxx ($CXX, else g++)
        except exc.InvalidCxxCompiler as err:  # torch's own error names no way out
            raise RuntimeError(f"features.compile = true needs a C++ compiler ({config.cpp.cxx[-1]}) for torch.compile; "
                               "install one (apt install g++) or set features.compile: false in params.yaml") from err
        logging.getLogger("torch.utils.cpp_extension").setLevel(logging.ERROR)  # "no CUDA runtime": moot on the CPU
        _COMPILED[key] = torch.compile(backbone, options={"freezing": True})
    return _COMPILED[key]


@torch.inference_mode()
def compute_maps(backbone: Backbone, rgb: torch.Tensor, device: torch.device, prec: str, compile: bool = False) -> np.ndarray:
    """One batch: uint8 (B, 3, H, W) -> float16 (B, C, h, w) maps on the CPU. With `compile` (where `compiles`
    says it applies) the compiled backbone runs one image at a time: one input shape, so one compilation, and
    EfficientNet's large early maps of one image stay in cache (in trials, batches of 2 ran at half the speed and
    batches of 8 at a third)."""
    x = rgb.to(device, non_blocking=True).float()
    fast = prec == "bf16-autocast"
    if fast:
        x = x.contiguous(memory_format=torch.channels_last)
    if compiles(compile, prec, device):
        net = compiled(backbone)
        out = torch.cat([net(xi, None) for xi in x.split(1)])
    else:
        out = backbone(x, torch.bfloat16 if fast else None)
    return out.float().contiguous().cpu().numpy().astype(DTYPE)


def _save_done(path: Path, done: np.ndarray) -> None:
    with atomic_write(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, done)


def extract(
    backbone: Backbone,
    images: Sequence[str],
    path: str | Path,
    *,
    image_format: str = "rgb",
    height: int = 480,
    width: int = 640,
    batch_size: int = 16,
    workers: int = 2,
    fast: bool = True,
    compile: bool = False,
    device: str = "auto",
    desc: str = "",
    jitter: int = 0,
    degrade: Degradation | None = None,
    part: tuple[int, int] | None = None,
) -> FeatureStore | None:
    """Make (or reuse, or resume) the store at `path` for `images`; return it once complete.

    Batches are fixed ranges of `batch_size` images, so a resumed run computes exactly the batches an
    uninterrupted run would have, and the bytes are the same. `jitter` = k > 0 stores the k-th
    colour-jittered copy of the images instead (see `color_jitter`); `degrade` turns every image into a thumbnail
    first (`images.degraded`). `part` = (i, n): compute only the i-th
    of n contiguous ranges of batches into the shared partial store, and publish nothing (returns None);
    several processes or GPUs can so fill one store, and a final call without `part` completes it."""
    path = Path(path)
    dev = choose_device(device)
    prec = precision(fast, dev)
    compile = compiles(compile, prec, dev)
    from ..models.backbones import output_shape

    shape = output_shape(backbone.name, height, width)
    if min(shape[1:]) < 1:
        raise ValueError(f"features.height x width = {height}x{width} is too small for backbone {backbone.name}")
    expect = identity(backbone, images, image_format, shape, height, width, prec, jitter, compile, degrade)
    complete = _complete(path, expect)
    if complete is not None:
        return complete
    partial = path.with_name(f".{path.name}.partial")
    n = len(images)
    n_batches = -(-n // batch_size)
    with _locked(path):  # processes filling parts of one store agree on its partial folder
        done = _open_partial(partial, {**expect, "batch_size": batch_size}, (n, *shape), n_batches)
    mine = DONE if part is None else f"done-part{part[0]}of{part[1]}.npy"
    wanted = np.ones(n_batches, dtype=bool) if part is None else np.isin(
        np.arange(n_batches), np.array_split(np.arange(n_batches), part[1])[part[0]])
    own = done & wanted if part is not None else done

    todo = [list(range(b * batch_size, min((b + 1) * batch_size, n))) for b in np.flatnonzero(wanted & ~done)]
    loader = DataLoader(
        BackboneInputs(images, image_format, height, width, jitter, degrade), batch_sampler=todo, num_workers=workers,
        pin_memory=dev.type == "cuda",
    )
    backbone.trunk.to(dev)
    if prec == "bf16-autocast":
        backbone.trunk.to(memory_format=torch.channels_last)
    offset = data_offset(partial / MAPS)
    row_bytes = int(np.prod(shape)) * np.dtype(DTYPE).itemsize
    left = sum(len(b) for b in todo)
    bar = progress(total=n, initial=n - left, desc=desc or path.name, unit="img")
    with (partial / MAPS).open("r+b") as fh:
        for idx, rgb in loader:
            maps = compute_maps(backbone, rgb, dev, prec, compile)
            with space_for(path.parent, left * row_bytes, f"the {len(images)}-image store {path.name}"):
                _write_batch(fh, offset + int(idx[0]) * row_bytes, maps)
                own[int(idx[0]) // batch_size] = True
                _save_done(partial / mine, own)
            left -= len(idx)
            bar.update(len(idx))
    bar.close()
    if part is not None:
        return None
    return _publish(partial, path, expect, n_batches, dev)


def _complete(path: Path, expect: dict) -> FeatureStore | None:
    """The store at `path` when it is complete and holds what `expect` describes; else None, a stale one removed."""
    if not path.exists():
        return None
    try:
        store = open_store(path, expect)
        print(f"reusing complete store {path}")
        return store
    except (StaleStoreError, FileNotFoundError, json.JSONDecodeError) as err:
        print(f"rebuilding {path}: {err}")
        shutil.rmtree(path)
        return None


def _publish(partial: Path, path: Path, expect: dict, n_batches: int, dev: torch.device) -> FeatureStore:
    """Rename a partial store whose every batch is done into place, with its index (no timing in it: identical
    runs give identical bytes)."""
    with _locked(path):
        if not _done(partial, n_batches).all():
            raise RuntimeError(f"{partial}: batches are still missing after this run; rerun to complete the store")
        index = {**expect, "made": {"device": dev.type, "torch": torch.__version__}}
        (partial / INDEX).write_text(json.dumps(index))
        for f in partial.glob("done*.npy"):
            f.unlink()
        os.replace(partial, path)
    return open_store(path, expect)


def _write_batch(fh, at: int, maps: np.ndarray) -> None:
    """One batch's maps at byte `at` of the partial maps file, on disk before the batch is marked done."""
    fh.seek(at)
    fh.write(maps.tobytes())  # plain writes: no resident memory map, memory bounded by the batch
    fh.flush()
    os.fsync(fh.fileno())


@contextmanager
def _locked(path: Path):
    """An exclusive lock beside the store at `path`, held by one process at a time. The lock file is opened
    read-only (flock needs no write access): once DVC has cached the stage's outputs it is a read-only hard
    link into DVC's cache (.dvc/config: cache.type hardlink), which must never be opened for writing."""
    lock = path.with_name(f".{path.name}.lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock, os.O_RDONLY | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def _done(partial: Path, n_batches: int) -> np.ndarray:
    """Which batches of a partial store are written, by this process or any part worker."""
    done = np.zeros(n_batches, dtype=bool)
    for f in partial.glob("done*.npy"):
        try:
            d = np.load(f)
        except (ValueError, EOFError, OSError):  # a marker being rewritten right now: its batches count later
            continue
        if len(d) == n_batches:
            done |= d
    return done


def _open_partial(partial: Path, identity: dict, shape: tuple, n_batches: int) -> np.ndarray:
    """Reuse a partial store made for the same identity (returning its done batches), else start a new one."""
    if (partial / INDEX).is_file() and json.loads((partial / INDEX).read_text()) == identity:
        return _done(partial, n_batches)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    create_npy(partial / MAPS, shape)
    (partial / INDEX).write_text(json.dumps(identity))
    done = np.zeros(n_batches, dtype=bool)
    _save_done(partial / DONE, done)
    return done


def extract_traversal(backbone, backbone_params, features_params, traversal, path: str | Path, name: str, jitter: int = 0,
                      part: tuple[int, int] | None = None):
    """One store of `traversal`'s images (`jitter` = k: their k-th colour-jittered copy) as the features params
    make it: `extract` with those params, the one call the features stage and the train stage's jittered copies share."""
    fp = features_params
    return extract(backbone, traversal.images, path, image_format=traversal.image_format, height=fp.height, width=fp.width,
                   batch_size=fp.batch_size, workers=fp.workers, fast=fp.fast, compile=fp.compile, device=fp.device,
                   desc=f"{backbone_params.name} {name}", jitter=jitter, degrade=traversal.degrade, part=part)
