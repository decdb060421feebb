"""The feature store: each image's backbone map computed once, kept as float16 on disk, read by later stages.

One store per (backbone, weights, resolution, traversal): `maps.npy`, an (N, C, H, W) float16 array that
later stages memory-map or read a batch at a time, and `index.json`, which records what the maps are
(image paths, shape, backbone, weights identity, preprocessing, precision). A store whose index does not
match what is asked for is stale and is never used. A store is built in a `.partial` folder, a fixed batch
at a time, with the finished batches recorded, so a killed run resumes where it stopped and gives the same
bytes; it is renamed into place only when complete.
"""
from __future__ import annotations

import argparse
import fcntl
import json
import logging
import os
import shutil
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset
from .progress import progress

from .backbones import Backbone
from .data import Degradation
from .images import read_image
from .io import atomic_write, space_for

FORMAT_VERSION = 1  # part of every store's identity: bump it when a code change alters the stored maps
MAPS, INDEX, DONE = "maps.npy", "index.json", "done.npy"
DTYPE = np.float16


class StaleStoreError(RuntimeError):
    """A store on disk that does not hold what was asked for (other images, weights, resolution, ...)."""


# ---------------------------------------------------------------- reading

def _data_offset(path: Path) -> int:
    """Byte offset of the array data in a .npy file (after its header)."""
    with path.open("rb") as fh:
        version = np.lib.format.read_magic(fh)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        read_header(fh)
        return fh.tell()


def _create_npy(path: Path, shape: tuple[int, ...]) -> None:
    """An .npy file of `shape` float16 zeros, sparse on disk until written."""
    with path.open("wb") as fh:
        np.lib.format.write_array_header_2_0(
            fh, {"descr": np.lib.format.dtype_to_descr(np.dtype(DTYPE)), "fortran_order": False, "shape": shape})
        fh.truncate(fh.tell() + int(np.prod(shape)) * np.dtype(DTYPE).itemsize)


@dataclass(frozen=True, eq=False)
class FeatureStore:
    """A complete store: the maps of one traversal's images under one backbone configuration."""

    path: Path
    index: dict

    @property
    def images(self) -> list[str]:
        return self.index["images"]

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return tuple(self.index["shape"])

    def __len__(self) -> int:
        return self.shape[0]

    @property
    def maps(self) -> np.ndarray:
        """All maps as a read-only memory map (touches disk only where indexed)."""
        return np.load(self.path / MAPS, mmap_mode="r")

    def rows(self, images: Sequence[str]) -> np.ndarray:
        """Row of each image path in this store; KeyError names the first image it does not hold."""
        where = {p: i for i, p in enumerate(self.images)}
        missing = [p for p in images if p not in where]
        if missing:
            raise KeyError(f"{self.path}: {len(missing)} image(s) not in the store, e.g. {missing[0]}; rerun the features stage")
        return np.fromiter((where[p] for p in images), dtype=np.int64, count=len(images))

    def read(self, rows: np.ndarray) -> np.ndarray:
        """The maps at `rows` as a float16 array, read with plain file reads (no resident memory map)."""
        rows = np.asarray(rows, dtype=np.int64)
        per_row = int(np.prod(self.shape[1:]))
        nbytes = per_row * np.dtype(DTYPE).itemsize
        out = np.empty((len(rows), *self.shape[1:]), dtype=DTYPE)
        offset = _data_offset(self.path / MAPS)
        with (self.path / MAPS).open("rb", buffering=0) as fh:
            order = np.argsort(rows, kind="stable")
            i = 0
            while i < len(order):  # read each run of consecutive rows in one call
                j = i
                while j + 1 < len(order) and rows[order[j + 1]] == rows[order[j]] + 1:
                    j += 1
                start, count = rows[order[i]], j - i + 1
                buf = os.pread(fh.fileno(), nbytes * count, offset + int(start) * nbytes)
                out[order[i:j + 1]] = np.frombuffer(buf, dtype=DTYPE).reshape(count, *self.shape[1:])
                i = j + 1
        return out

    def read_columns(self, rows: np.ndarray, a: int, b: int) -> np.ndarray:
        """Columns a..b of the flattened maps at `rows`, (len(rows), b - a) float16, one plain read per row:
        how a PCA reads a block of columns of maps too large to hold (whole rows go through `read`)."""
        per_row = int(np.prod(self.shape[1:]))
        if a == 0 and b == per_row:
            return self.read(rows).reshape(len(rows), per_row)
        size = np.dtype(DTYPE).itemsize
        out = np.empty((len(rows), b - a), dtype=DTYPE)
        offset = _data_offset(self.path / MAPS) + a * size
        with (self.path / MAPS).open("rb", buffering=0) as fh:
            for i, r in enumerate(np.asarray(rows, dtype=np.int64)):
                out[i] = np.frombuffer(os.pread(fh.fileno(), (b - a) * size, offset + int(r) * per_row * size), dtype=DTYPE)
        return out


def open_store(path: str | Path, expect: dict | None = None) -> FeatureStore:
    """Open a complete store; with `expect` (an identity from `identity`), refuse a stale one."""
    path = Path(path)
    index_file = path / INDEX
    if not index_file.is_file() or not (path / MAPS).is_file():
        raise FileNotFoundError(f"{path}: no complete feature store here; run the features stage (dvc repro features)")
    index = json.loads(index_file.read_text())
    if expect is not None:
        diff = sorted(k for k in set(expect) | set(index) if k != "made" and expect.get(k) != index.get(k))
        if diff:
            raise StaleStoreError(f"{path}: stale feature store, differs in {diff}; rerun the features stage")
    return FeatureStore(path=path, index=index)


# ---------------------------------------------------------------- writing

def bf16_supported() -> bool:
    """Whether this CPU runs bfloat16 natively (AVX512-BF16 or AMX); elsewhere bf16 autocast is slow."""
    for probe in (getattr(torch.cpu, "_is_avx512_bf16_supported", None), getattr(torch.cpu, "_is_amx_tile_supported", None)):
        try:
            if probe is not None and probe():
                return True
        except Exception:
            pass
    return False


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


def identity(backbone: Backbone, images: Sequence[str], image_format: str, shape, height: int, width: int, prec: str,
             jitter: int = 0, compiled: bool = False, degrade: Degradation | None = None) -> dict:
    """Everything that determines a store's bytes: two stores with equal identities hold the same maps. A store
    of degraded images (`data.Degradation`) says so; one of images as they are has no such key (as before it)."""
    return {
        "jitter": jitter,
        "version": FORMAT_VERSION,
        **backbone.identity(),
        "height": height,
        "width": width,
        "precision": prec,
        "compiled": compiled,  # torch.compile (features.compile): the same maps to ~2e-6, not the same bytes
        # leading layers the fast path keeps in fp32 (EfficientNet-Lite's first ones): they change the maps
        "fp32_steps": getattr(backbone.trunk, "fp32_steps", 0) if prec != "fp32" else 0,
        "dtype": np.dtype(DTYPE).name,
        "shape": [len(images), *shape],
        "image_format": image_format,
        **({"degrade": degrade.label} if degrade else {}),
        "images": list(images),
    }


JITTER = "~jitter"  # store name suffix of the k-th colour-jittered copy of a traversal's training images


def color_jitter(rgb: torch.Tensor, copy: int, i: int) -> torch.Tensor:
    """The authors' training augmentation, ColorJitter(0.7, 0.7, 0.7, 0.5) before the resize, drawn from a
    seed fixed by (copy, image index) so a copy is the same in every run and in every worker."""
    from torchvision.transforms import v2

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(1_000_003 * copy + i)
        return v2.ColorJitter(brightness=0.7, contrast=0.7, saturation=0.7, hue=0.5)(rgb)


class _Images(Dataset):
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


def compiles(compile: bool, prec: str, device: torch.device) -> bool:
    """Whether `features.compile` applies: to the fp32 path on the CPU only (the bf16 path and CUDA run eagerly)."""
    return compile and prec == "fp32" and device.type == "cpu"


_COMPILED: dict[int, object] = {}  # id(trunk) -> its compiled backbone, made once per process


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
    EfficientNet's large early maps of one image stay in cache (in trials, batches of 2 ran at half the speed and batches of 8 at a third)."""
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
    from .backbones import output_shape

    shape = output_shape(backbone.name, height, width)
    if min(shape[1:]) < 1:
        raise ValueError(f"features.height x width = {height}x{width} is too small for backbone {backbone.name}")
    expect = identity(backbone, images, image_format, shape, height, width, prec, jitter, compile, degrade)
    if path.exists():
        try:
            store = open_store(path, expect)
            print(f"reusing complete store {path}")
            return store
        except (StaleStoreError, FileNotFoundError, json.JSONDecodeError) as err:
            print(f"rebuilding {path}: {err}")
            shutil.rmtree(path)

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
        _Images(images, image_format, height, width, jitter, degrade), batch_sampler=todo, num_workers=workers,
        pin_memory=dev.type == "cuda",
    )
    backbone.trunk.to(dev)
    if prec == "bf16-autocast":
        backbone.trunk.to(memory_format=torch.channels_last)
    offset = _data_offset(partial / MAPS)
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
    with _locked(path):
        if not _done(partial, n_batches).all():
            raise RuntimeError(f"{partial}: batches are still missing after this run; rerun to complete the store")
        index = {**expect, "made": {"device": dev.type, "torch": torch.__version__}}  # no timing: identical runs, identical bytes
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
    """An exclusive lock beside the store at `path`, held by one process at a time."""
    lock = path.with_name(f".{path.name}.lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    with lock.open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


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
    _create_npy(partial / MAPS, shape)
    (partial / INDEX).write_text(json.dumps(identity))
    done = np.zeros(n_batches, dtype=bool)
    _save_done(partial / DONE, done)
    return done


def prune(root: str | Path, keep: Sequence[str | Path]) -> list[Path]:
    """Remove everything under `root` that is not one of the `keep` stores (old configurations, partials)."""
    root, keep = Path(root), {Path(k).resolve() for k in keep}
    removed = []
    for store_dir in sorted(root.glob("*/*")):  # stores and .partial folders
        if store_dir.is_dir() and store_dir.resolve() not in keep:
            shutil.rmtree(store_dir)
            removed.append(store_dir)
    for d in root.glob("*"):
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()
    return removed


def store_name(backbone: str, height: int, width: int) -> str:
    """Folder of a backbone's stores under the features root, e.g. `efficientnet_lite0-480x640`. Each backbone
    is listed once in params, so this is unique; its weights are recorded (and checked) in each index."""
    return f"{backbone}-{height}x{width}"


def store_dir(root: str | Path, backbone_params, features_params) -> Path:
    """Folder holding one backbone configuration's stores (one sub-folder per traversal)."""
    fp = features_params
    return Path(root) / store_name(backbone_params.name, fp.height, fp.width)


def build(features_params, split, root: str | Path, part: tuple[int, int] | None = None) -> "pd.DataFrame":
    """The features stage: for every configured backbone, a store per traversal of the images the split
    uses (`Split.used`), and `features.jitter_copies` colour-jittered stores of each traversal's training
    images; anything else under `root` is removed. Returns one row per store: what it holds and how long
    this run took for it (about 0 s when a complete store was reused). With `part` = (i, n), only that share
    of every store is computed (see `extract`) and nothing is published or removed."""
    import pandas as pd

    from .backbones import load_backbone

    fp, rows, keep = features_params, [], []
    used = split.used()
    jobs = []
    for name in store_names(split, fp.jitter_copies):
        base, _, k = name.partition(JITTER)
        jobs.append((name, used[name], 0) if not k else (name, split.in_region(base, "train"), int(k)))
    for bp in fp.backbones:
        backbone = load_backbone(bp.name, bp.weights, bp.preprocess)
        for name, trav, jitter in jobs:
            path = store_dir(root, bp, fp) / name
            started = time.perf_counter()
            store = extract(
                backbone, trav.images, path, image_format=trav.image_format, height=fp.height, width=fp.width,
                batch_size=fp.batch_size, workers=fp.workers, fast=fp.fast, compile=fp.compile, device=fp.device,
                desc=f"{bp.name} {name}", jitter=jitter, degrade=trav.degrade, part=part,
            )
            seconds = time.perf_counter() - started
            if store is None:
                continue
            keep.append(path)
            rows.append({
                "backbone": bp.name, "weights": store.index["weights"], "store": name, "images": len(store),
                "map (C, H, W)": "x".join(map(str, store.shape[1:])), "precision": store.index["precision"],
                "compiled": store.index.get("compiled", False),
                "MB": round((path / MAPS).stat().st_size / 2**20, 1), "seconds": round(seconds, 1),
                "images/s": round(len(store) / seconds, 2) if seconds > 1 else None,
            })
    removed = prune(root, keep) if part is None else []
    if removed:
        print("removed stores of other configurations:", *removed, sep="\n  ")
    return pd.DataFrame(rows)


def store_names(split, jitter_copies: int = 0) -> list[str]:
    """The stores the features stage makes for a split: one per traversal in use, then the k-th jittered
    copy of each traversal's training images (`<traversal>~jitter<k>`) for k = 1 .. jitter_copies."""
    used = list(split.used())
    jittered = [f"{n}{JITTER}{k}" for k in range(1, jitter_copies + 1) for n in used if (split.regions[n] == "train").any()]
    return used + jittered


def open_stores(root: str | Path, backbone_params, features_params, names) -> dict[str, FeatureStore]:
    """The complete stores of one backbone configuration, by store name (see `store_names`)."""
    folder, fp = store_dir(root, backbone_params, features_params), features_params
    stores = {n: open_store(folder / n) for n in names}
    for n, st in stores.items():
        got = (st.index["backbone"], st.index["height"], st.index["width"])
        if got != (backbone_params.name, fp.height, fp.width):
            raise StaleStoreError(f"{st.path}: holds {got}, params ask for {(backbone_params.name, fp.height, fp.width)}; rerun the features stage")
    return stores


def main(argv: list[str] | None = None) -> int:
    """`python -m caevpr.features --part i/n`: compute the i-th of n shares of every store the features stage
    makes, e.g. one per GPU (CUDA_VISIBLE_DEVICES=i); then `dvc repro` completes and publishes the stores."""
    from . import params, split

    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--part", required=True, help="i/n, 0 <= i < n")
    ap.add_argument("--split", default="data/split")
    ap.add_argument("--out", default="data/features")
    args = ap.parse_args(argv)
    try:
        i, n = (int(x) for x in args.part.split("/"))
        if not 0 <= i < n:
            raise ValueError
    except ValueError:
        ap.error(f"--part {args.part!r}: expected i/n with 0 <= i < n, e.g. 0/2")
    P = params.load(args.params)
    print(build(P.features, split.load(args.split), args.out, part=(i, n)).to_string())
    return 0


if __name__ == "__main__":
    sys.exit(main())
