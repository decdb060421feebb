"""From a method to its descriptors: the `Context` of stores, fitted PCAs and trained CAEs a method is computed
from, the function that turns a batch of maps into its descriptors (the one definition the evaluation and
`caevpr describe` share), and the loading of that context."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..models.pca import PCA_KINDS, PCAModel, fit_pca
from ..models.pooling import POOLINGS, flat_normalised, pool
from ..models.projection import RandomProjection
from ..retrieval import search
from ..run.progress import note
from ..store import checkpoints
from ..store.features import FeatureStore
from .methods import Method, distinct, pca_path


@dataclass
class Context:
    """What describing images needs: per backbone its stores, fitted PCAs and trained CAEs."""

    stores: dict[str, dict[str, FeatureStore]]  # backbone -> store name -> store
    pcas: dict[tuple[str, int], PCAModel] = field(default_factory=dict)  # (backbone, dim)
    caes: dict[str, torch.nn.Module] = field(default_factory=dict)  # config name -> model
    netvlad: torch.nn.Module | None = None
    gem_p: float = 3.0
    chunk: int = 1024
    # one PCA's codes of the traversals described last, (backbone, dim, traversal, images) -> (N, dim): PCA, its
    # whitening and the regularised one scale the same projection, the costly part for a long map
    pca_codes: dict[tuple, np.ndarray] = field(default_factory=dict)
    # a whitened CAE's codes, (config, traversal, images) -> its chunks' (n, dim) codes: the CAE's method and its
    # whitenings (`cae_whiten`) describe the same traversals with the same encoder; the oldest are dropped beyond
    # CAE_CODES_BYTES (`_cae_chunks`)
    cae_codes: dict[tuple, list[np.ndarray]] = field(default_factory=dict)
    # the Gram root of the pair projected last, (backbone, database, images, query, images) -> (N, N): every
    # random projection of one pair's maps samples from it (evaluate.pair_descriptors)
    gram_roots: dict[tuple, torch.Tensor] = field(default_factory=dict)
    # method name -> what its fitted or trained part was made from (a PCA's training maps and dimension, a CAE's
    # weights, a whitening's CAE and maps; {} for a method with none): part of its saved scores' identity
    # (evaluate.score_identity). A method without an entry (NetVLAD) is always scored afresh.
    made_from: dict[str, dict] = field(default_factory=dict)

    def weights(self) -> dict[str, str]:
        """backbone -> the identity of the weights its maps were made with (a SHA-256 for files and folders)."""
        return {b: next(iter(stores.values())).index["weights"] for b, stores in self.stores.items()}


def _chunked(store: FeatureStore, rows: np.ndarray, fn, chunk: int) -> np.ndarray:
    return np.concatenate([fn(store.read(rows[a:a + chunk])) for a in range(0, len(rows), chunk)])


def map_fn(method: Method, ctx: Context) -> Callable[[np.ndarray], np.ndarray]:
    """What turns a batch of backbone maps (N, C, H, W) into the method's (N, dim) float32 descriptors,
    L2-normalised: the one definition the evaluation and `caevpr describe` both use."""
    if method.kind == "raw":
        return lambda m: flat_normalised(m).astype(np.float32)
    if method.kind in POOLINGS:
        return lambda m: pool(m, method.kind, ctx.gem_p)
    if method.kind == "rp":
        return RandomProjection(method.dim).project
    if method.kind in PCA_KINDS:
        pca = ctx.pcas[(method.backbone, int(method.config))]
        whiten, shrunk = method.kind != "pca", method.kind == "pca_whiten_reg"
        return lambda m: pca.project(m, whiten, shrunk).astype(np.float32)
    if method.kind == "cae":
        model = ctx.caes[method.config]
        device = next(model.parameters()).device
        return lambda m: model.describe(torch.from_numpy(m).float().to(device)).cpu().numpy()
    if method.kind == "cae_whiten":
        codes, whiten = map_fn(Method("cae", method.backbone, 0, config=method.cae_config), ctx), _whitening(method, ctx)
        return lambda m: whiten(codes(m))
    if method.kind == "netvlad":
        pca = ctx.pcas[("vgg16", "netvlad")]
        return lambda m: pca.project(ctx.netvlad(torch.from_numpy(m).float()).numpy(), whiten=True)
    raise ValueError(f"method {method.name!r} cannot be computed here")


CHUNK = {"cae": 256, "cae_whiten": 256, "netvlad": 64}  # maps per batch where the default chunk would take too much memory


def descriptors(method: Method, ctx: Context, traversal) -> search.Descriptors:
    """The method's descriptors of a traversal's images (the raw map is read from the store as needed)."""
    store = ctx.stores[method.backbone][traversal.name]
    rows = store.rows(traversal.images)
    if method.kind == "raw":
        return search.RawMaps(store, rows)
    if method.kind in PCA_KINDS:  # exactly map_fn's projection, made once for the three PCA kinds
        pca = ctx.pcas[(method.backbone, int(method.config))]
        key = (method.backbone, int(method.config), traversal.name, traversal.images)
        if key not in ctx.pca_codes:
            ctx.pca_codes = {k: v for k, v in ctx.pca_codes.items() if k[:2] == key[:2]}  # one PCA's codes at a time
            ctx.pca_codes[key] = _chunked(store, rows, pca.codes, ctx.chunk)
        return search.InMemory(pca.scale(ctx.pca_codes[key], method.kind != "pca", method.kind == "pca_whiten_reg").astype(np.float32))
    if method.kind in ("cae", "cae_whiten") and ("cae", _cae_of(method)) in ctx.pcas:
        chunks = _cae_chunks(method, ctx, store, rows, traversal)
        if method.kind == "cae":
            return search.InMemory(np.concatenate(chunks))
        return search.InMemory(np.concatenate([_whitening(method, ctx)(c) for c in chunks]))
    return search.InMemory(_chunked(store, rows, map_fn(method, ctx), CHUNK.get(method.kind, ctx.chunk)))


def _whitening(method: Method, ctx: Context) -> Callable[[np.ndarray], np.ndarray]:
    """A `cae_whiten` method's step from its CAE's codes to its descriptors (float32), in `map_fn` and in the cached
    path of `descriptors` alike."""
    pca = ctx.pcas[("cae", method.config)]
    return lambda codes: pca.project(codes, whiten=True).astype(np.float32)


CAE_CODES_BYTES = 4 << 30  # Context.cae_codes keeps at most this much (the real AlexNet run's seven c1 CAEs: about 0.7 GB)


def _cae_of(method: Method) -> str:
    return method.config if method.kind == "cae" else method.cae_config


def _cae_chunks(method: Method, ctx: Context, store: FeatureStore, rows: np.ndarray, traversal) -> list[np.ndarray]:
    """A whitened CAE's codes of a traversal, chunk by chunk as `map_fn` makes them, encoded once for the CAE's
    method and each of its whitenings (exactly the arrays each would make: the same chunks, the same bytes)."""
    key = (_cae_of(method), traversal.name, traversal.images)
    if key not in ctx.cae_codes:
        codes, chunk = map_fn(Method("cae", method.backbone, 0, config=key[0]), ctx), CHUNK["cae"]
        ctx.cae_codes[key] = [codes(store.read(rows[a:a + chunk])) for a in range(0, len(rows), chunk)]
        while sum(c.nbytes for v in ctx.cae_codes.values() for c in v) > CAE_CODES_BYTES and len(ctx.cae_codes) > 1:
            del ctx.cae_codes[next(iter(ctx.cae_codes))]  # the oldest first: encoded again if asked for again
    return ctx.cae_codes[key]


def load_context(P, available: list[Method], features_dir, baselines_dir, models_dir, store_names,
                 split=None) -> tuple[Context, list[Method]]:
    """Open what the methods need; returns the context and the methods with their actual dimensions (a PCA
    fitted on fewer training maps than asked has as many components as maps). A whitened CAE's PCA is the one the
    train stage saved in its folder (baselines.code_whitening), or for a folder made before it did, fitted here on
    the CAE's descriptors of the `split`'s training region (its codes of every training map: minutes for AlexNet's)."""
    from dataclasses import replace

    from ..store.checkpoints import LAST, load_model
    from ..store.features import open_stores

    from ..store.mapsets import region_set
    from ..store.scores import weights_digest

    ctx = Context(stores={}, gem_p=P.evaluate.gem_p, chunk=P.evaluate.chunk)
    out, training_maps = [], {}

    def trained_on(backbone: str) -> str | None:  # the fingerprint of the maps the backbone's fits were made from
        if split is not None and backbone not in training_maps:
            training_maps[backbone] = region_set(split, ctx.stores[backbone], "train").fingerprint()
        return training_maps.get(backbone)

    for m in available:
        bp = next(b for b in P.features.backbones if b.name == m.backbone)
        if m.backbone not in ctx.stores:
            ctx.stores[m.backbone] = open_stores(features_dir, bp, P.features, store_names)
        shape = next(iter(ctx.stores[m.backbone].values())).shape[1:]
        if m.kind in PCA_KINDS:
            key = (m.backbone, m.dim)
            if key not in ctx.pcas:
                ctx.pcas[key] = PCAModel.load(pca_path(baselines_dir, m.backbone, f"pca-{m.dim}"))
            if trained_on(m.backbone):
                ctx.made_from[m.name] = {"training maps": trained_on(m.backbone), "asked": m.dim, "components": ctx.pcas[key].dim}
            m = replace(m, dim=ctx.pcas[key].dim)
        elif m.kind == "netvlad":
            from ..models.netvlad import load_netvlad

            ctx.netvlad = load_netvlad(P.evaluate.netvlad)
            ctx.pcas[("vgg16", "netvlad")] = PCAModel.load(pca_path(baselines_dir, "vgg16", f"netvlad-pca-{m.dim}"))
            m = replace(m, dim=ctx.pcas[("vgg16", "netvlad")].dim)
        elif m.kind == "cae":
            ctx.caes[m.config] = load_model(Path(models_dir) / m.config / LAST, shape)
            ctx.made_from[m.name] = {"weights": weights_digest(ctx.caes[m.config])}
        elif m.kind == "cae_whiten":
            if split is None:
                raise ValueError(f"{m.name}: fitting a whitened CAE needs the split (load_context(..., split=...))")
            if m.cae_config not in ctx.caes:
                ctx.caes[m.cae_config] = load_model(Path(models_dir) / m.cae_config / LAST, shape)
            fit = ("cae", m.cae_config)  # one fit per CAE, to its largest whitening; the smaller are its first components
            saved = Path(models_dir) / m.cae_config / checkpoints.WHITENING  # the train stage's (baselines.code_whitening)
            record = saved.with_name("whitening.json")
            if fit not in ctx.pcas and saved.is_file():
                ctx.pcas[fit] = PCAModel.load(saved)
                made = json.loads(record.read_text()) if record.is_file() else None
                ctx.made_from[m.cae_config + "+whitening"] = made and {"maps": made["maps"], "dim": made["dim"]}
            if fit not in ctx.pcas:  # a model folder made before the train stage saved it
                codes = map_fn(Method("cae", m.backbone, 0, config=m.cae_config), ctx)
                maps = region_set(split, ctx.stores[m.backbone], "train")
                started = time.perf_counter()
                largest = max(x.dim for x in available if x.kind == "cae_whiten" and x.cae_config == m.cae_config)
                ctx.pcas[fit] = fit_pca(maps, largest, transform=codes)
                ctx.made_from[m.cae_config + "+whitening"] = {"maps": maps.fingerprint(), "dim": largest}
                note(f"evaluate: the codes of {m.cae_config} PCA-fitted on {len(maps)} training maps ({time.perf_counter() - started:.0f} s)")
            ctx.pcas[("cae", m.config)] = ctx.pcas[fit].truncated(m.dim)
            whitening = ctx.made_from[m.cae_config + "+whitening"]
            if whitening:  # a saved whitening without its record (made from what?) is always scored afresh
                ctx.made_from[m.name] = {"weights": weights_digest(ctx.caes[m.cae_config]), "whitening": whitening,
                                         "components": ctx.pcas[("cae", m.config)].dim}
            m = replace(m, dim=ctx.pcas[("cae", m.config)].dim)
        elif m.kind in ("raw", "rp", *POOLINGS):
            ctx.made_from[m.name] = {}  # the stores' maps only (a projection's seed is the method's)
        out.append(m)
    return ctx, distinct(out)
