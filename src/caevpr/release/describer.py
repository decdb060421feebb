"""Descriptors of any images with a trained model, exactly as the pipeline computes them.

The images go through the feature stage's own decoding, resize and backbone (`extract.BackboneInputs`,
`extract.compute_maps`, maps rounded to float16 as the store keeps them), then the CAE's layer norm, encoder
and L2 normalisation (`CAE.describe`), or a baseline the pipeline fitted (raw map, pooling, PCA). Work is done
in chunks saved beside the output, so a killed run over a big folder resumes where it stopped; the result
goes to a descriptor file (`descriptor_files`).
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from ..datasets.images import IMAGE_SUFFIXES, natural_key
from ..run.atomic import atomic_write
from ..run.progress import progress
from ..store import extract
from .compact import model_backbone, model_cae
from .modelcard import ModelCard, read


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


class Describer:
    """Turns images into descriptors with one trained model folder and one method."""

    def __init__(self, model_dir: str | Path, method: str = "cae", baselines_dir: str | Path = "data/baselines",
                 device: str = "auto", weights: str | None = None):
        self.card: ModelCard = read(model_dir)
        c = self.card
        self.device = extract.choose_device(device)
        self.backbone = model_backbone(c, model_dir, weights)
        want = c.precision
        self.precision = extract.precision(want != "fp32", self.device)
        if self.precision != want:
            print(f"note: the model's maps were made in {want}; this device gives {self.precision}, so descriptors differ slightly")
        elif c.compiled and not extract.compiles(True, self.precision, self.device):
            print("note: the model's maps were made by the compiled backbone (fp32, CPU); here it runs eagerly, "
                  "so descriptors differ slightly")
        self.method = method
        self._fn = self._method_fn(method, Path(model_dir), Path(baselines_dir))

    def _method_fn(self, method: str, model_dir: Path, baselines_dir: Path):
        """The evaluation's own descriptor function (`registry.map_fn`) for `method` on this model's backbone."""
        from ..methods import registry

        m, ctx = registry.option(method, self.card), registry.Context(stores={})
        m.family.prepare(m, ctx, lambda: model_cae(self.card, model_dir).to(self.device), baselines_dir)
        return registry.map_fn(m, ctx)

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
                loader = DataLoader(extract.BackboneInputs(names, fmt, c.height, c.width), batch_size=batch_size,
                                    num_workers=workers)
                rows = []
                for _, rgb in loader:
                    maps = extract.compute_maps(self.backbone, rgb, self.device, self.precision, c.compiled)  # float16, as stored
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
