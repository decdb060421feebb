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
    # one PCA's codes of the traversals described last, (backbone, dim, traversal, images) -> (N, dim): PCA, its
    # whitening and the regularised one scale the same projection, the costly part for a long map
    pca_codes: dict[tuple, np.ndarray] = field(default_factory=dict)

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
    if method.kind in baselines.PCA_KINDS:
        pca = ctx.pcas[(method.backbone, int(method.config))]
        whiten, shrunk = method.kind != "pca", method.kind == "pca_whiten_reg"
        return lambda m: pca.project(m, whiten, shrunk).astype(np.float32)
    if method.kind == "cae":
        model = ctx.caes[method.config]
        device = next(model.parameters()).device
        return lambda m: model.describe(torch.from_numpy(m).float().to(device)).cpu().numpy()
    if method.kind == "cae_whiten":
        codes, pca = map_fn(Method("cae", method.backbone, 0, config=method.cae_config), ctx), ctx.pcas[("cae", method.config)]
        return lambda m: pca.project(codes(m), whiten=True).astype(np.float32)
    if method.kind == "netvlad":
        pca = ctx.pcas[("vgg16", "netvlad")]
        return lambda m: pca.project(ctx.netvlad(torch.from_numpy(m).float()).numpy(), whiten=True)
    raise ValueError(f"method {method.name!r} cannot be computed here")


CHUNK = {"cae": 256, "cae_whiten": 256, "netvlad": 64}  # maps per batch where the default chunk would take too much memory


def descriptors(method: Method, ctx: Context, traversal) -> retrieval.Descriptors:
    """The method's descriptors of a traversal's images (the raw map is read from the store as needed)."""
    store = ctx.stores[method.backbone][traversal.name]
    rows = store.rows(traversal.images)
    if method.kind == "raw":
        return retrieval.RawMaps(store, rows)
    if method.kind in baselines.PCA_KINDS:  # exactly map_fn's projection, made once for the three PCA kinds
        pca = ctx.pcas[(method.backbone, int(method.config))]
        key = (method.backbone, int(method.config), traversal.name, traversal.images)
        if key not in ctx.pca_codes:
            ctx.pca_codes = {k: v for k, v in ctx.pca_codes.items() if k[:2] == key[:2]}  # one PCA's codes at a time
            ctx.pca_codes[key] = _chunked(store, rows, pca.codes, ctx.chunk)
        return retrieval.InMemory(pca.scale(ctx.pca_codes[key], method.kind != "pca", method.kind == "pca_whiten_reg").astype(np.float32))
    return retrieval.InMemory(_chunked(store, rows, map_fn(method, ctx), CHUNK.get(method.kind, ctx.chunk)))


@dataclass
class MethodResult:
    """Everything measured for one method on one pair."""

    method: Method
    recall: dict[int, float]
    pr: metrics.PRCurve
    distances: retrieval.DistanceHistograms
    neighbours: retrieval.Neighbours  # top-k per query
    intervals: dict[str, stats.Interval] = field(default_factory=dict)  # "R@1", "AP": 95% block bootstrap (add_intervals)
    first_correct: np.ndarray | None = None  # per query: rank of the first correct match (1-based), 0: none in the top max(recall_at)
    validation: dict[str, float] | None = None  # R@N and AP on the validation queries (evaluate_method's validation_pair)

    @property
    def top1_correct(self) -> np.ndarray:
        return self.first_correct == 1

    @property
    def top1_similarity(self) -> np.ndarray:
        return self.neighbours.similarity[:, 0]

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


def evaluate_method(method: Method, ctx: Context, pair: EvalPair, recall_at, keep: int, bins: int,
                    validation_pair: EvalPair | None = None) -> MethodResult:
    """Score one method on a test pair and, with `validation_pair`, on its validation queries too (`validate`),
    describing a database both share once."""
    started = time.perf_counter()
    db, q = pair_descriptors(method, ctx, pair)
    nn = retrieval.top_k(q, db, max(max(recall_at), keep), chunk=ctx.chunk)
    hit = metrics.correct_matrix(nn, pair.positives)[:, :max(recall_at)]
    result = MethodResult(
        first_correct=np.where(hit.any(axis=1), hit.argmax(axis=1) + 1, 0),
        method=method,
        recall=metrics.recall_at_n(nn, pair.positives, recall_at, database_size=len(db)),
        pr=metrics.pr_curve(nn, pair.positives),
        distances=retrieval.distance_histograms(q, db, pair.positives, bins=bins, chunk=ctx.chunk),
        neighbours=retrieval.Neighbours(nn.index[:, :keep], nn.similarity[:, :keep]),
    )
    n = min(recall_at)
    if validation_pair is not None:
        shared = method.kind != "rp" and validation_pair.database.images == pair.database.images
        result.validation = validate(method, ctx, validation_pair, recall_at, database=db if shared else None)
    note(f"evaluate {pair.name}: {method.label}: R@{n} {result.recall[n]:.3f}, AP {result.pr.ap:.3f} "
         f"({time.perf_counter() - started:.0f} s)" + ("" if result.validation is None else
                                                       f"; validation R@{n} {result.validation[f'R@{n}']:.3f}, AP {result.validation['AP']:.3f}"))
    return result


def ground_truth_window(pair: EvalPair) -> int:
    """The pair's ground-truth window in queries: the median number of database images a query counts as
    correct (5 for Nordland's +-2 frames). A block of the bootstrap is never shorter, so that queries that
    share correct matches stay together."""
    return int(np.median([len(p) for p in pair.positives])) if pair.positives else 1


def block_plan(results: list[MethodResult], pair: EvalPair) -> stats.BlockPlan:
    """How the pair's queries are resampled for every method's interval and every paired test (stats.block_length
    on the methods' per-query top-1 correctness, floored at the ground-truth window)."""
    return stats.block_length([r.top1_correct for r in results], ground_truth_window(pair))


def add_intervals(results: list[MethodResult], plan: stats.BlockPlan, recall_at) -> None:
    """Every method's 95% block-bootstrap intervals of each Recall@N and of AP, on the same resamples (the
    plan's), so that their intervals are comparable and paired differences can be drawn from them."""
    if not results or not len(results[0].first_correct):
        return
    idx = plan.indices(len(results[0].first_correct))
    for r in results:
        fc = r.first_correct
        r.intervals = {f"R@{n}": stats.mean_interval((fc > 0) & (fc <= n), idx=idx) for n in recall_at}
        r.intervals["AP"] = stats.ap_interval(r.top1_correct, r.top1_similarity, idx=idx)


def validate(method: Method, ctx: Context, pair: EvalPair, recall_at, database: retrieval.Descriptors | None = None) -> dict[str, float]:
    """A method's Recall@N and AP on a validation pair (the validation region's queries against the same database,
    or against the validation region's frames under the paper's protocol): what the report chooses a family's
    best member (a CAE's PCA rival) by, never the test queries. Only the nearest neighbours are computed (no
    distances, no intervals); `database`: its descriptors when the test pair already made them."""
    if database is None:
        database, q = pair_descriptors(method, ctx, pair)
    else:
        q = descriptors(method, ctx, pair.query)
    nn = retrieval.top_k(q, database, max(recall_at), chunk=ctx.chunk)
    return {**{f"R@{n}": v for n, v in metrics.recall_at_n(nn, pair.positives, recall_at, database_size=len(database)).items()},
            "AP": metrics.pr_curve(nn, pair.positives).ap}


PR_FILE, DISTANCES_FILE = "pr.csv", "distances.csv"  # under reports/plots/<pair>/
PER_QUERY_FILE, VALIDATION_FILE = "per_query.csv", "validation.json"  # under reports/eval/<pair>/


def write_results(pair: EvalPair, results: list[MethodResult], unavailable: list[Method], folder: str | Path,
                  plots_folder: str | Path, metrics_file: str | Path, weights: dict[str, str] | None = None,
                  plan: stats.BlockPlan | None = None, validation: dict | None = None,
                  validation_pair: EvalPair | None = None) -> None:
    """Per pair: `folder`/metrics.json (every number, `weights`: each backbone's weights identity, and the
    bootstrap's block `plan`), retrievals.csv (top-k per query), per_query.csv (per method and query: the rank
    of the first correct match, the top-1 decision and its similarity at full float32 precision: what paired
    tests and means over seeds resample) and, for a pair with a validation region, validation.json (`validate`
    on `validation_pair`); `plots_folder`/pr.csv (every method's precision-recall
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
        "bootstrap": (plan or stats.BlockPlan(1, 1, float("nan"))).as_dict(),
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
    per_query = pd.DataFrame({  # what paired tests and means over seeds resample
        "method": np.repeat([r.method.name for r in results], pair.n_queries),
        "query": np.tile(np.arange(pair.n_queries), len(results)),
        "rank": np.concatenate([r.first_correct for r in results]) if results else np.zeros(0, int),
        "top1_correct": np.concatenate([r.top1_correct for r in results]).astype(int) if results else np.zeros(0, int),
        "top1_similarity": np.concatenate([r.top1_similarity for r in results]) if results else np.zeros(0, np.float32),
    })
    val = None if validation is None else {"pair": validation_pair.name if validation_pair else "",
                                           "queries": validation_pair.n_queries if validation_pair else 0,
                                           "methods": validation}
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
        per_query.to_csv(out / PER_QUERY_FILE, index=False, float_format="%.9g")  # float32 exactly
        if val is not None:
            (out / VALIDATION_FILE).write_text(json.dumps(val, indent=1))
        for path, df in tables.items():
            target = out / path.relative_to(folder) if path.is_relative_to(folder) else plots_out / path.relative_to(plots_folder)
            target.parent.mkdir(parents=True, exist_ok=True)
            df.to_csv(target, index=False, float_format="%.6g")
    with atomic_write(metrics_file) as tmp:
        Path(tmp).write_text(json.dumps(flat, indent=1))


def load_context(P, available: list[Method], features_dir, baselines_dir, models_dir, store_names,
                 split=None) -> tuple[Context, list[Method]]:
    """Open what the methods need; returns the context and the methods with their actual dimensions (a PCA
    fitted on fewer training maps than asked has as many components as maps). A whitened CAE's PCA is the one the
    train stage saved in its folder (baselines.code_whitening), or for a folder made before it did, fitted here on
    the CAE's descriptors of the `split`'s training region (its codes of every training map: minutes for AlexNet's)."""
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
        if m.kind in baselines.PCA_KINDS:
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
        elif m.kind == "cae_whiten":
            if split is None:
                raise ValueError(f"{m.name}: fitting a whitened CAE needs the split (load_context(..., split=...))")
            from .train import region_set

            if m.cae_config not in ctx.caes:
                ctx.caes[m.cae_config] = load_model(Path(models_dir) / m.cae_config / LAST, shape)
            fit = ("cae", m.cae_config)  # one fit per CAE, to its largest whitening; the smaller are its first components
            saved = Path(models_dir) / m.cae_config / baselines.WHITENING  # the train stage's (baselines.code_whitening)
            if fit not in ctx.pcas and saved.is_file():
                ctx.pcas[fit] = baselines.PCAModel.load(saved)
            if fit not in ctx.pcas:  # a model folder made before the train stage saved it
                codes = map_fn(Method("cae", m.backbone, 0, config=m.cae_config), ctx)
                maps = region_set(split, ctx.stores[m.backbone], "train")
                started = time.perf_counter()
                largest = max(x.dim for x in available if x.kind == "cae_whiten" and x.cae_config == m.cae_config)
                ctx.pcas[fit] = baselines.fit_pca(maps, largest, transform=codes)
                note(f"evaluate: the codes of {m.cae_config} PCA-fitted on {len(maps)} training maps ({time.perf_counter() - started:.0f} s)")
            ctx.pcas[("cae", m.config)] = ctx.pcas[fit].truncated(m.dim)
            m = replace(m, dim=ctx.pcas[("cae", m.config)].dim)
        out.append(m)
    return ctx, distinct(out)
