"""Scoring every descriptor method on one evaluation pair: Recall@N, PR/AP, distance distributions, top-k.

Each `methods.Method` (raw map, pooling, PCA, a trained CAE, NetVLAD) is computed from a `Context`, which
holds what computing them needs (feature stores, fitted PCAs, trained CAEs). Every method is scored on the
same queries and database, and its results are written as data files that the report stage reads.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import torch

from . import baselines, metrics, retrieval, stats
from .data import EvalPair
from .features import FeatureStore
from .io import atomic_dir, atomic_write
from .methods import Method, distinct, pca_path, slug
from .progress import note


@dataclass
class Context:
    """What describing images needs: per backbone its stores, fitted PCAs and trained CAEs."""

    stores: dict[str, dict[str, FeatureStore]]  # backbone -> store name -> store
    pcas: dict[tuple[str, int], baselines.PCAModel] = field(default_factory=dict)  # (backbone, dim)
    caes: dict[str, torch.nn.Module] = field(default_factory=dict)  # config name -> model
    netvlad: torch.nn.Module | None = None
    gem_p: float = 3.0
    chunk: int = 1024

    def weights(self) -> dict[str, str]:
        """backbone -> the identity of the weights its maps were made with (a SHA-256 for files and folders)."""
        return {b: next(iter(stores.values())).index["weights"] for b, stores in self.stores.items()}


def _chunked(store: FeatureStore, rows: np.ndarray, fn, chunk: int) -> np.ndarray:
    return np.concatenate([fn(store.read(rows[a:a + chunk])) for a in range(0, len(rows), chunk)])


def map_fn(method: Method, ctx: Context) -> Callable[[np.ndarray], np.ndarray]:
    """What turns a batch of backbone maps (N, C, H, W) into the method's (N, dim) float32 descriptors,
    L2-normalised: the one definition the evaluation and `caevpr describe` both use."""
    if method.kind == "raw":
        return lambda m: baselines._flat_normalised(m).astype(np.float32)
    if method.kind in baselines.POOLINGS:
        return lambda m: baselines.pool(m, method.kind, ctx.gem_p)
    if method.kind == "rp":
        return baselines.RandomProjection(method.dim).project
    if method.kind in ("pca", "pca_whiten"):
        pca = ctx.pcas[(method.backbone, int(method.config))]
        return lambda m: pca.project(m, method.kind == "pca_whiten").astype(np.float32)
    if method.kind == "cae":
        model = ctx.caes[method.config]
        device = next(model.parameters()).device
        return lambda m: model.describe(torch.from_numpy(m).float().to(device)).cpu().numpy()
    if method.kind == "netvlad":
        pca = ctx.pcas[("vgg16", "netvlad")]
        return lambda m: pca.project(ctx.netvlad(torch.from_numpy(m).float()).numpy(), whiten=True)
    raise ValueError(f"method {method.name!r} cannot be computed here")


CHUNK = {"cae": 256, "netvlad": 64}  # maps per batch where the default chunk would take too much memory


def descriptors(method: Method, ctx: Context, traversal) -> retrieval.Descriptors:
    """The method's descriptors of a traversal's images (the raw map is read from the store as needed)."""
    store = ctx.stores[method.backbone][traversal.name]
    rows = store.rows(traversal.images)
    if method.kind == "raw":
        return retrieval.RawMaps(store, rows)
    return retrieval.InMemory(_chunked(store, rows, map_fn(method, ctx), CHUNK.get(method.kind, ctx.chunk)))


@dataclass
class MethodResult:
    """Everything measured for one method on one pair."""

    method: Method
    recall: dict[int, float]
    pr: metrics.PRCurve
    distances: retrieval.DistanceHistograms
    neighbours: retrieval.Neighbours  # top-k per query
    intervals: dict[str, stats.Interval] = field(default_factory=dict)  # "R@1", "AP": 95% bootstrap over queries
    first_correct: np.ndarray | None = None  # per query: rank of the first correct match (1-based), 0: none in the top max(recall_at)

    def summary(self) -> dict:
        m = self.method
        out = {"label": m.label, "kind": m.kind, "backbone": m.backbone, "group": m.group, "seed": m.seed,
               "dim": m.dim, "AP": self.pr.ap,
               "AP (recall of queries)": self.pr.ap_of_queries}
        out.update({f"R@{n}": r for n, r in self.recall.items()})
        out["R@100%P"] = self.pr.recall_at_full_precision()
        out["R@100%P (recall of queries)"] = self.pr.recall_at_full_precision(of_queries=True)
        out["distance gap"] = self.distances.gap
        for k, iv in self.intervals.items():  # flat floats, so that dvc metrics show lists them too
            out[f"{k} low"], out[f"{k} high"] = iv.low, iv.high
        return out


def pair_descriptors(method: Method, ctx: Context, pair: EvalPair) -> tuple[retrieval.Descriptors, retrieval.Descriptors]:
    """(database, queries) descriptors of a pair. A random projection of fewer maps than its dimension is
    sampled for both at once (`RandomProjection.project_together`), the same law as one drawn matrix."""
    if method.kind != "rp":
        return descriptors(method, ctx, pair.database), descriptors(method, ctx, pair.query)
    from .train import MapSet

    stores = ctx.stores[method.backbone]
    parts = [(stores[t.name], stores[t.name].rows(t.images)) for t in (pair.database, pair.query)]
    if sum(len(r) for _, r in parts) > method.dim:  # then drawing the matrix costs less than the Gram matrix
        return descriptors(method, ctx, pair.database), descriptors(method, ctx, pair.query)
    z = baselines.RandomProjection(method.dim).project_together(MapSet.of(parts))
    return retrieval.InMemory(z[:len(parts[0][1])]), retrieval.InMemory(z[len(parts[0][1]):])


def evaluate_method(method: Method, ctx: Context, pair: EvalPair, recall_at, keep: int, bins: int) -> MethodResult:
    started = time.perf_counter()
    db, q = pair_descriptors(method, ctx, pair)
    nn = retrieval.top_k(q, db, max(max(recall_at), keep), chunk=ctx.chunk)
    hit = metrics.correct_matrix(nn, pair.positives)[:, :max(recall_at)]
    result = MethodResult(
        first_correct=np.where(hit.any(axis=1), hit.argmax(axis=1) + 1, 0),
        intervals=query_intervals(nn, pair.positives, recall_at),
        method=method,
        recall=metrics.recall_at_n(nn, pair.positives, recall_at),
        pr=metrics.pr_curve(nn, pair.positives),
        distances=retrieval.distance_histograms(q, db, pair.positives, bins=bins, chunk=ctx.chunk),
        neighbours=retrieval.Neighbours(nn.index[:, :keep], nn.similarity[:, :keep]),
    )
    n = min(recall_at)
    note(f"evaluate {pair.name}: {method.label}: R@{n} {result.recall[n]:.3f}, AP {result.pr.ap:.3f} "
         f"({time.perf_counter() - started:.0f} s)")
    return result


def query_intervals(nn: retrieval.Neighbours, positives, recall_at) -> dict[str, stats.Interval]:
    """95% bootstrap intervals over the pair's queries of every Recall@N and of AP (fixed seed, the same
    resamples for every method of the pair, so their intervals are comparable)."""
    hit = metrics.correct_matrix(nn, positives)
    if not len(hit):
        return {}
    idx = stats.resample_indices(len(hit))
    out = {f"R@{n}": stats.mean_interval(hit[:, :n].any(axis=1), idx=idx) for n in recall_at}
    out["AP"] = stats.ap_interval(hit[:, 0], nn.similarity[:, 0], idx=idx)
    return out


PR_FILE, DISTANCES_FILE = "pr.csv", "distances.csv"  # under reports/plots/<pair>/


def write_results(pair: EvalPair, results: list[MethodResult], unavailable: list[Method], folder: str | Path,
                  plots_folder: str | Path, metrics_file: str | Path, weights: dict[str, str] | None = None) -> None:
    """Per pair: `folder`/metrics.json (every number, and `weights`: each backbone's weights identity),
    retrievals.csv (top-k per query) and first_correct.csv
    (the rank of each query's first correct match); `plots_folder`/pr.csv (every method's precision-recall
    curve: `dvc plots show` draws them in one chart per pair) and distances.csv (true and false match counts
    per L2-distance bin); and the flat DVC metrics file."""
    folder, plots_folder = Path(folder), Path(plots_folder)
    summary = {
        "pair": pair.name, "label": pair.meta.get("label", pair.name), "region": pair.region,
        "queries": pair.n_queries, "database": len(pair.database), "criterion": pair.criterion,
        "AP convention": "AP and R@100%P: recall over correct top-1 decisions (the authors' code); "
                         "'(recall of queries)': recall over queries with a true match",
        "methods": {r.method.name: r.summary() for r in results},
        "not available": {m.name: f"not available: needs {m.missing}" for m in unavailable},
        "weights": dict(weights or {}),
    }
    flat = {r.method.name: {k: round(v, 4) for k, v in r.summary().items() if k.startswith(("AP", "R@")) and "queries" not in k}
            for r in results}
    tables = {
        plots_folder / PR_FILE: pd.concat([pd.DataFrame({
            "method": r.method.curve_label, "name": r.method.name, "order": np.arange(len(r.pr.recall)), "recall": r.pr.recall,
            "precision": r.pr.precision, "recall_of_queries": r.pr.recall_of_queries}) for r in results]) if results else pd.DataFrame(),
        plots_folder / DISTANCES_FILE: pd.concat([pd.DataFrame({
            "method": r.method.curve_label, "name": r.method.name,
            "distance": (r.distances.edges[:-1] + r.distances.edges[1:]) / 2,
            "true": r.distances.true_counts, "false": r.distances.false_counts}) for r in results]) if results else pd.DataFrame(),
    }
    tables[folder / "first_correct.csv"] = pd.DataFrame({  # what a mean over seeds needs to resample queries
        "method": np.repeat([r.method.name for r in results], pair.n_queries),
        "query": np.tile(np.arange(pair.n_queries), len(results)),
        "rank": np.concatenate([r.first_correct for r in results]) if results else np.zeros(0, int),
    })
    gt = [set(p.tolist()) for p in pair.positives]
    tables[folder / "retrievals.csv"] = pd.concat([pd.DataFrame({
        "method": r.method.name,
        "query": np.repeat(np.asarray(pair.query.images), r.neighbours.index.shape[1]),
        "rank": np.tile(np.arange(1, r.neighbours.index.shape[1] + 1), pair.n_queries),
        "database": np.asarray(pair.database.images)[r.neighbours.index.ravel()],
        "similarity": r.neighbours.similarity.ravel(),
        "correct": [int(j) in gt[i] for i, row in enumerate(r.neighbours.index) for j in row],
    }) for r in results])
    # both folders are written aside and each renamed into place whole, then the DVC metrics file: a run
    # killed part-way leaves the previous results (or none), never a mix that looks complete
    with atomic_dir(folder) as out, atomic_dir(plots_folder) as plots_out:
        (out / "metrics.json").write_text(json.dumps(summary, indent=1))
        for path, df in tables.items():
            target = out / path.relative_to(folder) if path.is_relative_to(folder) else plots_out / path.relative_to(plots_folder)
            target.parent.mkdir(parents=True, exist_ok=True)
            df.to_csv(target, index=False, float_format="%.6g")
    with atomic_write(metrics_file) as tmp:
        Path(tmp).write_text(json.dumps(flat, indent=1))


def load_context(P, available: list[Method], features_dir, baselines_dir, models_dir, store_names) -> tuple[Context, list[Method]]:
    """Open what the methods need; returns the context and the methods with their actual dimensions (a PCA
    fitted on fewer training maps than asked has as many components as maps)."""
    from dataclasses import replace

    from .features import open_stores
    from .train import LAST, load_model

    ctx = Context(stores={}, gem_p=P.evaluate.gem_p, chunk=P.evaluate.chunk)
    out = []
    for m in available:
        bp = next(b for b in P.features.backbones if b.name == m.backbone)
        if m.backbone not in ctx.stores:
            ctx.stores[m.backbone] = open_stores(features_dir, bp, P.features, store_names)
        shape = next(iter(ctx.stores[m.backbone].values())).shape[1:]
        if m.kind in ("pca", "pca_whiten"):
            key = (m.backbone, m.dim)
            if key not in ctx.pcas:
                ctx.pcas[key] = baselines.PCAModel.load(pca_path(baselines_dir, m.backbone, f"pca-{m.dim}"))
            m = replace(m, dim=ctx.pcas[key].dim)
        elif m.kind == "netvlad":
            from .netvlad import load_netvlad

            ctx.netvlad = load_netvlad(P.evaluate.netvlad)
            ctx.pcas[("vgg16", "netvlad")] = baselines.PCAModel.load(pca_path(baselines_dir, "vgg16", f"netvlad-pca-{m.dim}"))
            m = replace(m, dim=ctx.pcas[("vgg16", "netvlad")].dim)
        elif m.kind == "cae":
            ctx.caes[m.config] = load_model(Path(models_dir) / m.config / LAST, shape)
        out.append(m)
    return ctx, distinct(out)
