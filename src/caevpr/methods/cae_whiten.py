"""`cae_whiten` (beyond the paper): a c1 CAE's codes PCA-whitened, as NetVLAD always is before it is compared, by a
PCA of the CAE's descriptors of the training region, at the CAE's dimension and at WHITENED_CAE_DIM where that is
smaller. The train stage fits and saves that PCA beside the CAE (`code_whitening`)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from ..models.cae_name import CAEName
from ..models.pca import PCAModel, fit_pca
from ..retrieval import search
from ..run.atomic import atomic_write, file_digest
from ..run.progress import note
from ..store import checkpoints
from ..store.scores import weights_digest
from . import cae
from .method import Family, Method

KIND = "cae_whiten"
WHITENED_CAE_DIM = 1024  # besides its own dimension, every c1 CAE's codes are PCA-whitened to this one
RECORD = "whitening.json"  # beside checkpoints.WHITENING: the weights and maps it was made from


def whitens(name: CAEName) -> bool:
    """Whether the evaluation whitens a CAE's codes: the c1 CAEs of the train lists (not a recipe's)."""
    return name.plain_c1


def whitened_caes(caes: list[Method]) -> list[Method]:
    """Every whitened method of `caes` (cae methods): per c1 CAE, its dimension and WHITENED_CAE_DIM where smaller."""
    return [Method(KIND, m.backbone, d, config=f"{m.config}+w{d}") for m in caes if whitens(m.cae_name)
            for d in sorted({m.dim, min(m.dim, WHITENED_CAE_DIM)})]


def code_whitening(model, maps, folder: str | Path) -> PCAModel:
    """The PCA of a trained CAE's descriptors of the training maps `maps`, to as many components as its dimension
    (capped at the rank): what "OursA + whitening" projects with, at the CAE's dimension and, by its first components,
    at 1024. Made by the train stage and saved in the CAE's folder beside a record of the weights and maps it was
    made from, so that each evaluate stage loads it rather than describing every training map again; a saved one
    made from the same weights and maps is taken up as it is."""
    folder = Path(folder)
    made_from = {"weights": file_digest(folder / checkpoints.LAST), "maps": maps.fingerprint(), "dim": model.dim}
    record = folder / RECORD
    if (folder / checkpoints.WHITENING).is_file() and record.is_file() and json.loads(record.read_text()) == made_from:
        return PCAModel.load(folder / checkpoints.WHITENING)
    device = next(model.parameters()).device
    pca = fit_pca(maps, model.dim, out=folder / checkpoints.WHITENING,
                  transform=lambda m: model.describe(torch.from_numpy(m).float().to(device)).cpu().numpy())
    with atomic_write(record) as tmp:
        Path(tmp).write_text(json.dumps(made_from))
    return pca


def _whitening(m: Method, ctx):
    """A whitened method's step from its CAE's codes to its descriptors (float32), in `map_fn` and in the cached
    path of `descriptors` alike."""
    pca = ctx.pcas[(cae.KIND, m.config)]
    return lambda codes: pca.project(codes, whiten=True).astype(np.float32)


class WhitenedCAEs(Family):
    kinds = {KIND: "CAE + whitening"}
    colours = {KIND: "darkred"}
    trained = True
    chunk = 256

    def listed(self, P, backbone):
        return whitened_caes(cae.cae_methods(P, backbone)) if P.evaluate.whiten_caes else []

    def load(self, m, ctx, sources):
        """The whitening the train stage saved in the CAE's folder (`code_whitening`) or, for a folder made before it
        did, fitted here on the CAE's descriptors of the split's training region (minutes for AlexNet's)."""
        from ..store.mapsets import region_set

        if sources.split is None:
            raise ValueError(f"{m.name}: fitting a whitened CAE needs the split (load_context(..., split=...))")
        folder = Path(sources.models_dir) / m.cae_config
        if m.cae_config not in ctx.caes:
            ctx.caes[m.cae_config] = checkpoints.load_model(folder / checkpoints.LAST, ctx.map_shape(m.backbone))
        fit = (cae.KIND, m.cae_config)  # one fit per CAE, to its largest whitening; the smaller are its first components
        saved, record = folder / checkpoints.WHITENING, folder / RECORD
        if fit not in ctx.pcas and saved.is_file():
            ctx.pcas[fit] = PCAModel.load(saved)
            made = json.loads(record.read_text()) if record.is_file() else None
            ctx.made_from[m.cae_config + "+whitening"] = made and {"maps": made["maps"], "dim": made["dim"]}
        if fit not in ctx.pcas:  # a model folder made before the train stage saved it
            maps = region_set(sources.split, ctx.stores[m.backbone], "train")
            started = time.perf_counter()
            largest = max(x.dim for x in sources.available if x.kind == KIND and x.cae_config == m.cae_config)
            ctx.pcas[fit] = fit_pca(maps, largest, transform=cae.encode(ctx, m.cae_config))
            ctx.made_from[m.cae_config + "+whitening"] = {"maps": maps.fingerprint(), "dim": largest}
            note(f"evaluate: the codes of {m.cae_config} PCA-fitted on {len(maps)} training maps ({time.perf_counter() - started:.0f} s)")
        ctx.pcas[(cae.KIND, m.config)] = ctx.pcas[fit].truncated(m.dim)
        whitening = ctx.made_from[m.cae_config + "+whitening"]
        if whitening:  # a saved whitening without its record (made from what?) is always scored afresh
            ctx.made_from[m.name] = {"weights": weights_digest(ctx.caes[m.cae_config]), "whitening": whitening,
                                     "components": ctx.pcas[(cae.KIND, m.config)].dim}
        return Method(m.kind, m.backbone, ctx.pcas[(cae.KIND, m.config)].dim, m.config, m.missing)

    def map_fn(self, m, ctx):
        codes, whiten = cae.encode(ctx, m.cae_config), _whitening(m, ctx)
        return lambda maps: whiten(codes(maps))

    def descriptors(self, m, ctx, store, rows, traversal):
        chunks = cae.code_chunks(ctx, m.cae_config, store, rows, traversal)
        return search.InMemory(np.concatenate([_whitening(m, ctx)(c) for c in chunks]))

    def label(self, m):
        return cae.cae_label(m, " + whitening")

    def distinct_key(self, m):
        return m.kind, m.backbone, m.cae_config, m.dim


FAMILY = WhitenedCAEs()
