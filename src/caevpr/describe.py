"""Descriptors of any images with a trained model, exactly as the pipeline computes them, and the files
other tools read them from.

The images go through the feature stage's own decoding, resize and backbone (`features._Images`,
`features.compute_maps`, maps rounded to float16 as the store keeps them), then the CAE's layer norm, encoder
and L2 normalisation (`CAE.describe`), or a baseline the pipeline fitted (raw map, pooling, PCA). Work is done
in chunks saved beside the output, so a killed run over a big folder resumes where it stopped.

Descriptor files, by extension: `.npy` (float32 matrix) with a `.txt` image list beside it (the layout of
VPR-methods-evaluation); `.h5` in hloc's global-descriptor layout (one group per image name holding a
`global_descriptor` dataset); `.faiss` (an inner-product flat index: cosine similarity on L2-normalised rows)
with a `.txt` image list.
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from . import baselines, features
from .backbones import Backbone, WeightsError, load_backbone
from .cae import CAE
from .images import IMAGE_SUFFIXES, natural_key
from .io import atomic_write
from .modelcard import ModelCard, ModelError, read
from .progress import progress
from .train import LAST, load_model

SUFFIXES = (".npy", ".h5", ".faiss")
COMPACT = "last.fp16.pt"  # a published model folder's weights (caevpr.publish), beside its model.json
TEST_METRICS = "test.json"  # a published model folder's test metrics per pair, from its run's evaluation


@dataclass
class DescriptorSet:
    """L2-normalised descriptors (N, D) float32 of the images named `names` (in the same order)."""

    names: list[str]
    vectors: np.ndarray

    @property
    def dim(self) -> int:
        return int(self.vectors.shape[1])


def gather(inputs: list[str]) -> list[Path]:
    """The images named by `inputs`: image files, folders (their images, recursively, in natural order),
    glob patterns, or `.txt` files listing one image per line. Anything else stops, naming it."""
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted((f for f in p.rglob("*") if f.suffix.lower() in IMAGE_SUFFIXES and not f.name.startswith(".")),
                           key=lambda f: (f.parent.as_posix(), natural_key(f)))
            if not found:
                raise FileNotFoundError(f"{p}: no images in this folder (looked for {', '.join(IMAGE_SUFFIXES)})")
            out += found
        elif p.suffix == ".txt" and p.is_file():
            lines = [ln.strip() for ln in p.read_text().splitlines() if ln.strip()]
            out += [Path(ln) if Path(ln).is_absolute() else p.parent / ln for ln in lines]
        elif p.is_file():
            out.append(p)
        elif any(c in item for c in "*?["):
            matches = sorted(Path(m) for m in glob.glob(item, recursive=True))
            if not matches:
                raise FileNotFoundError(f"{item}: the pattern matches no file")
            out += matches
        else:
            raise FileNotFoundError(f"{item}: no such image, folder, list file or pattern")
    if not out:
        raise FileNotFoundError("no images given")
    return out


def names_of(images: list[Path], root: str | Path | None = None) -> list[str]:
    """Image names relative to `root` (default: the images' deepest common folder), as hloc names them."""
    resolved = [p.resolve() for p in images]
    base = Path(root).resolve() if root else Path(os.path.commonpath([p.parent for p in resolved]))
    try:
        return [p.relative_to(base).as_posix() for p in resolved]
    except ValueError:
        raise ValueError(f"--root {root}: not a folder above every image (e.g. {images[0]})") from None


def model_backbone(card: ModelCard, model_dir: str | Path, weights: str | None = None) -> Backbone:
    """The frozen backbone a model was trained on, with its own weights (or `weights`, which must be the
    same: the card's weights identity is checked), so that its maps are the ones the CAE learned."""
    try:
        backbone = load_backbone(card.backbone, weights or card.weights, card.preprocess)
    except (WeightsError, FileNotFoundError, OSError) as err:
        raise ModelError(f"{model_dir}: its backbone {card.backbone} needs the weights {weights or card.weights!r} "
                         f"({card.weights_identity}), which cannot be loaded here: {err}; pass --weights FILE") from err
    if backbone.weights != card.weights_identity:
        raise ModelError(f"{model_dir}: trained on {card.backbone} maps made with weights {card.weights_identity}, but "
                         f"{weights or card.weights!r} gives {backbone.weights}; pass --weights with the model's own weights")
    return backbone


def save_compact(last: str | Path, path: str | Path) -> None:
    """Write a checkpoint's weights rounded to float16 (half the size of `last.pt`, a quarter of the optimiser
    state beside it), with its configuration and epoch: what a published model folder keeps."""
    ckpt = torch.load(last, map_location="cpu", weights_only=True)
    compact = {"config": ckpt["config"], "epoch": ckpt["epoch"],
               "model": {k: v.half() if v.is_floating_point() else v for k, v in ckpt["model"].items()}}
    with atomic_write(path) as tmp:
        torch.save(compact, tmp)


def model_cae(card: ModelCard, model_dir: str | Path) -> CAE:
    """The model folder's trained CAE (its evaluated, last-epoch weights: `last.pt`, or `last.fp16.pt` in a
    published folder, computed in float32 either way), in eval mode."""
    for name in (LAST, COMPACT):
        if (Path(model_dir) / name).is_file():
            return load_model(Path(model_dir) / name, card.in_shape).float()
    raise ModelError(f"{Path(model_dir) / LAST}: no trained weights; this model folder is incomplete (dvc repro)")


class Describer:
    """Turns images into descriptors with one trained model folder and one method."""

    def __init__(self, model_dir: str | Path, method: str = "cae", baselines_dir: str | Path = "data/baselines",
                 device: str = "auto", weights: str | None = None):
        self.card: ModelCard = read(model_dir)
        c = self.card
        self.device = features.choose_device(device)
        self.backbone = model_backbone(c, model_dir, weights)
        want = c.precision
        self.precision = features.precision(want != "fp32", self.device)
        if self.precision != want:
            print(f"note: the model's maps were made in {want}; this device gives {self.precision}, so descriptors differ slightly")
        elif c.compiled and not features.compiles(True, self.precision, self.device):
            print("note: the model's maps were made by the compiled backbone (fp32, CPU); here it runs eagerly, so descriptors differ slightly")
        self.method = method
        self._fn = self._method_fn(method, Path(model_dir), Path(baselines_dir))

    def _method_fn(self, method: str, model_dir: Path, baselines_dir: Path):
        """The evaluation's own descriptor function (`evaluate.map_fn`) for `method` on this model's backbone."""
        from .evaluate import Context, map_fn
        from .methods import Method

        c, ctx = self.card, Context(stores={})
        kind, _, dim = method.rpartition("-")
        if method == "cae":
            ctx.caes[c.config] = model_cae(c, model_dir).to(self.device)
            return map_fn(Method("cae", c.backbone, c.dim, config=c.config), ctx)
        if method == "raw" or method in baselines.POOLINGS:
            return map_fn(Method(method, c.backbone, 0), ctx)
        if kind in baselines.PCA_KINDS and dim.isdigit():
            path = baselines_dir / c.backbone / f"pca-{dim}.npz"
            if not path.is_file():
                raise ModelError(f"{path}: no fitted PCA for --method {method}; the baselines stage fits those of "
                                 f"evaluate.pca_dims (dvc repro baselines)")
            ctx.pcas[(c.backbone, int(dim))] = baselines.PCAModel.load(path)
            return map_fn(Method(kind, c.backbone, int(dim), config=dim), ctx)
        raise ValueError(f"--method {method!r}: choose cae, raw, gem, max, avg, pca-<dim> pca_whiten-<dim> or pca_whiten_reg-<dim>")

    def identity(self, images: list[Path]) -> dict:
        """What decides the descriptors: a partial run is resumed only for the same model, method and images."""
        listing = hashlib.sha256("\n".join(str(p.resolve()) for p in images).encode()).hexdigest()
        return {"card": json.loads(self.card.to_json()), "method": self.method, "precision": self.precision,
                "images": listing, "count": len(images)}

    def describe(self, images: list[Path], partial: Path, chunk: int = 256, batch_size: int = 16,
                 workers: int = 0, image_format: str | None = None) -> np.ndarray:
        """Descriptors of `images` (N, D) float32, `chunk` images at a time, each finished chunk saved in
        `partial` (a folder) so that a rerun with the same model, method and images skips it."""
        c = self.card
        ident = self.identity(images)
        if partial.exists():
            try:
                same = json.loads((partial / "identity.json").read_text()) == ident
            except (OSError, json.JSONDecodeError):
                same = False
            if not same:
                shutil.rmtree(partial)
        partial.mkdir(parents=True, exist_ok=True)
        (partial / "identity.json").write_text(json.dumps(ident))
        self.backbone.trunk.to(self.device)
        if self.precision == "bf16-autocast":
            self.backbone.trunk.to(memory_format=torch.channels_last)
        fmt = image_format or c.image_format
        starts = range(0, len(images), chunk)
        bar = progress(total=len(images), desc=f"describe ({self.method})", unit="img")
        out = []
        try:  # the bar closed first, so that an error's one line stands on its own
            for a in starts:
                part = partial / f"chunk-{a // chunk:06d}.npy"
                names = [str(p) for p in images[a:a + chunk]]
                if part.is_file():
                    out.append(np.load(part))
                    bar.update(len(names))
                    continue
                loader = DataLoader(features._Images(names, fmt, c.height, c.width), batch_size=batch_size,
                                    num_workers=workers)
                rows = []
                for _, rgb in loader:
                    maps = features.compute_maps(self.backbone, rgb, self.device, self.precision, c.compiled)  # float16, as stored
                    rows.append(self._fn(maps))
                    bar.update(len(rgb))
                vectors = np.concatenate(rows).astype(np.float32)
                with atomic_write(part, needed=vectors.nbytes) as tmp:
                    with open(tmp, "wb") as fh:
                        np.save(fh, vectors)
                out.append(vectors)
        finally:
            bar.close()
        return np.concatenate(out)


# ---------------------------------------------------------------------------------------- descriptor files

def _check_suffix(path: Path) -> None:
    if path.suffix not in SUFFIXES:
        raise ValueError(f"{path}: unknown descriptor file type; the name must end in {', '.join(SUFFIXES)}")


def list_file(path: str | Path) -> Path:
    """The image list beside a `.npy` or `.faiss` descriptor file (same name, `.txt`)."""
    return Path(path).with_suffix(".txt")


def save(path: str | Path, d: DescriptorSet) -> None:
    """Write `d` to `path` by its extension (see the module docstring), each file atomically."""
    path = Path(path)
    _check_suffix(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".h5":
        import h5py

        with atomic_write(path) as tmp:
            with h5py.File(tmp, "w") as fd:
                for name, v in zip(d.names, d.vectors):
                    fd.create_group(name).create_dataset("global_descriptor", data=v)
        return
    if path.suffix == ".npy":
        with atomic_write(path, needed=d.vectors.nbytes) as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, d.vectors)
    else:
        import faiss

        index = faiss.IndexFlatIP(d.dim)
        index.add(np.ascontiguousarray(d.vectors, dtype=np.float32))
        with atomic_write(path) as tmp:
            faiss.write_index(index, str(tmp))
    with atomic_write(list_file(path)) as tmp:
        Path(tmp).write_text("".join(f"{n}\n" for n in d.names))


def load(path: str | Path) -> DescriptorSet:
    """Read a descriptor file written by `save` (or by hloc, for `.h5`); a missing or broken file stops,
    naming it."""
    path = Path(path)
    _check_suffix(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such descriptor file (caevpr describe writes them)")
    if path.suffix == ".h5":
        import h5py

        names, rows = [], []
        with h5py.File(path, "r") as fd:
            def visit(name, obj):
                if isinstance(obj, h5py.Dataset) and name.endswith("global_descriptor"):
                    names.append(obj.parent.name.strip("/"))
                    rows.append(obj[()].astype(np.float32))
            fd.visititems(visit)
        if not rows:
            raise ValueError(f"{path}: no global_descriptor datasets (not a global-descriptor file)")
        return DescriptorSet(names, np.stack(rows))
    listing = list_file(path)
    if not listing.is_file():
        raise FileNotFoundError(f"{listing}: the image list of {path} is missing")
    names = listing.read_text().splitlines()
    if path.suffix == ".npy":
        vectors = np.load(path).astype(np.float32)
    else:
        import faiss

        index = faiss.read_index(str(path))
        vectors = index.reconstruct_n(0, index.ntotal)
    if len(names) != len(vectors):
        raise ValueError(f"{path}: {len(vectors)} descriptors but {len(names)} names in {listing}")
    return DescriptorSet(names, vectors)
