"""Scoring every descriptor method on one evaluation pair: Recall@N, PR/AP, distance distributions, top-k.

Each `methods.registry.Method` (raw map, pooling, PCA, a trained CAE, NetVLAD) is computed from a `Context`,
which holds what computing them needs (feature stores, fitted PCAs, trained CAEs). Every method is scored on the
same queries and database, and its results are written as data files that the report stage reads.
"""
from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass, field, fields
from datetime import date
from pathlib import Path

import numpy as np
import pandas as pd

from ..datasets.traversal import EvalPair
from ..retrieval import metrics, search, stats
from ..run import machine
from ..run.atomic import atomic_dir, atomic_write
from ..run.progress import note, progress
from ..run.provenance import git_state
from ..store import scores
from ..methods import registry
from ..methods.registry import Context, Method, descriptors, pair_descriptors


@dataclass
class MethodResult:
    """Everything measured for one method on one pair."""

    method: Method
    recall: dict[int, float]
    pr: metrics.PRCurve
    distances: search.DistanceHistograms
    neighbours: search.Neighbours  # top-k per query
    intervals: dict[str, stats.Interval] = field(default_factory=dict)  # "R@1", "AP": 95% block bootstrap (add_intervals)
    first_correct: np.ndarray | None = None  # per query: rank of the first correct match (1-based), 0: none in the top max(recall_at)
    validation: dict[str, float] | None = None  # R@N and AP on the validation queries (evaluate_method's validation_pair)
    computed: dict = field(default_factory=dict)  # where and when the scores were computed (store/scores.py), and in how many s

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


def score_identity(method: Method, ctx: Context, pair: EvalPair, recall_at, keep: int, bins: int,
                   validation_pair: EvalPair | None = None) -> dict | None:
    """What a method's scores on a pair are computed from (store/scores.py): the scoring's version and settings,
    the method, what its fitted or trained part was made from (`Context.made_from`), and per traversal the
    stores' weights, precision and images. None for a method that is always scored afresh (NetVLAD)."""
    from dataclasses import asdict

    from ..store.mapsets import MapSet

    if method.name not in ctx.made_from:
        return None
    stores = ctx.stores[method.backbone]

    def of_pair(p: EvalPair) -> dict:
        maps = {side: MapSet.of([(stores[t.name], stores[t.name].rows(t.images))]).fingerprint()
                for side, t in (("database", p.database), ("query", p.query))}
        return {**maps, "positives": scores.digest([np.asarray(x, np.int64) for x in p.positives])}

    return {"version": scores.SCORE_VERSION, "method": asdict(method), "made from": ctx.made_from[method.name],
            "pair": of_pair(pair), "validation": of_pair(validation_pair) if validation_pair else None,
            "recall_at": [int(n) for n in recall_at], "keep": int(keep), "bins": int(bins), "gem_p": float(ctx.gem_p)}


_PARTS = {"pr": metrics.PRCurve, "distances": search.DistanceHistograms, "neighbours": search.Neighbours}


def _as_piece(r: MethodResult) -> tuple[dict[str, np.ndarray], dict]:
    """A result's arrays (`<part>.<field>`) and small values, as store/scores.py saves them."""
    arrays, values = {"first_correct": r.first_correct}, {"recall": {str(n): v for n, v in r.recall.items()},
                                                          "validation": r.validation}
    for part in _PARTS:
        for f in fields(getattr(r, part)):
            v = getattr(getattr(r, part), f.name)
            if isinstance(v, np.ndarray):
                arrays[f"{part}.{f.name}"] = v
            else:
                values[f"{part}.{f.name}"] = v.item() if isinstance(v, np.generic) else v
    return arrays, values


def _from_piece(method: Method, piece: scores.Piece) -> MethodResult:
    a, v = piece.arrays, piece.values
    parts = {part: cls(**{f.name: a[f"{part}.{f.name}"] if f"{part}.{f.name}" in a else v[f"{part}.{f.name}"]
                          for f in fields(cls)}) for part, cls in _PARTS.items()}
    return MethodResult(method=method, recall={int(n): r for n, r in v["recall"].items()}, first_correct=a["first_correct"],
                        validation=v["validation"], computed={**piece.computed, "taken up": True}, **parts)


def evaluate_method(method: Method, ctx: Context, pair: EvalPair, recall_at, keep: int, bins: int,
                    validation_pair: EvalPair | None = None, saved: str | Path | None = None) -> MethodResult:
    """Score one method on a test pair and, with `validation_pair`, on its validation queries too (`validate`),
    describing a database both share once. With `saved` (a folder), a method whose scores were saved there for
    exactly this identity (`score_identity`) is taken up as it is, and one scored here is saved there at once
    (store/scores.py): an evaluation stopped part-way resumes method by method."""
    identity = score_identity(method, ctx, pair, recall_at, keep, bins, validation_pair) if saved else None
    if identity is not None and (piece := scores.load(saved, scores.key_of(method.name), identity)) is not None:
        result = _from_piece(method, piece)
        note(f"evaluate {pair.name}: {method.label}: taken up from {scores.path_of(saved, scores.key_of(method.name))} "
             f"(computed {piece.computed.get('date')} on {piece.computed.get('machine')}, commit {piece.computed.get('commit')})")
        return result
    result = _score(method, ctx, pair, recall_at, keep, bins, validation_pair)
    if identity is not None:
        scores.save(saved, scores.key_of(method.name), identity, *_as_piece(result), computed=result.computed)
    return result


@functools.cache
def _where() -> dict[str, str]:
    """This process's machine and commit, looked up once (a git call and a CPU probe), for every method it scores."""
    return {"machine": machine.label(machine.describe()), "commit": git_state()["commit"]}


def _score(method: Method, ctx: Context, pair: EvalPair, recall_at, keep: int, bins: int,
           validation_pair: EvalPair | None) -> MethodResult:
    started = time.perf_counter()
    db, q = pair_descriptors(method, ctx, pair)
    nn = search.top_k(q, db, max(max(recall_at), keep), chunk=ctx.chunk)
    hit = metrics.correct_matrix(nn, pair.positives)[:, :max(recall_at)]
    result = MethodResult(
        first_correct=np.where(hit.any(axis=1), hit.argmax(axis=1) + 1, 0),
        method=method,
        recall=metrics.recall_at_n(nn, pair.positives, recall_at, database_size=len(db)),
        pr=metrics.pr_curve(nn, pair.positives),
        distances=search.distance_histograms(q, db, pair.positives, bins=bins, chunk=ctx.chunk),
        neighbours=search.Neighbours(nn.index[:, :keep], nn.similarity[:, :keep]),
    )
    n = min(recall_at)
    if validation_pair is not None:
        shared = not method.family.together and validation_pair.database.images == pair.database.images
        result.validation = validate(method, ctx, validation_pair, recall_at, database=db if shared else None)
    result.computed = {**_where(),
                       "date": date.today().isoformat(), "seconds": round(time.perf_counter() - started, 1), "taken up": False}
    v = result.validation
    note(f"evaluate {pair.name}: {method.label}: R@{n} {result.recall[n]:.3f}, AP {result.pr.ap:.3f} "
         f"({time.perf_counter() - started:.0f} s)" + ("" if v is None else f"; validation R@{n} {v[f'R@{n}']:.3f}, AP {v['AP']:.3f}"))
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


def validate(method: Method, ctx: Context, pair: EvalPair, recall_at, database: search.Descriptors | None = None) -> dict[str, float]:
    """A method's Recall@N and AP on a validation pair (the validation region's queries against the same database,
    or against the validation region's frames under the paper's protocol): what the report chooses a family's
    best member (a CAE's PCA rival) by, never the test queries. Only the nearest neighbours are computed (no
    distances, no intervals); `database`: its descriptors when the test pair already made them."""
    if database is None:
        database, q = pair_descriptors(method, ctx, pair)
    else:
        q = descriptors(method, ctx, pair.query)
    nn = search.top_k(q, database, max(recall_at), chunk=ctx.chunk)
    return {**{f"R@{n}": v for n, v in metrics.recall_at_n(nn, pair.positives, recall_at, database_size=len(database)).items()},
            "AP": metrics.pr_curve(nn, pair.positives).ap}


@dataclass
class PairEvaluation:
    """One evaluate stage's outcome: every method's results on the pair's test queries (and their validation scores)."""

    pair: EvalPair
    validation_pair: EvalPair | None  # None for an evaluation-only dataset
    results: list[MethodResult]
    unavailable: list[Method]
    plan: stats.BlockPlan
    weights: dict[str, str]

    @property
    def validation(self) -> dict | None:
        return None if self.validation_pair is None else {r.method.name: r.validation for r in self.results}

    def table(self) -> pd.DataFrame:
        """One row per method: its summary and, where there are validation queries, its validation scores."""
        table = pd.DataFrame([r.summary() for r in self.results], index=[r.method.name for r in self.results])
        if self.validation is not None:
            table = table.join(pd.DataFrame(self.validation).T.add_prefix("validation "))
        return table

    def write(self, out: str | Path, plots_dir: str | Path, metrics_dir: str | Path = "reports/metrics") -> None:
        """`write_results` to `out`/<pair>, `plots_dir`/<pair> and `metrics_dir`/eval_<pair>.json."""
        name = self.pair.name
        write_results(self.pair, self.results, self.unavailable, Path(out) / name, Path(plots_dir) / name,
                      Path(metrics_dir) / f"eval_{name}.json", weights=self.weights, plan=self.plan,
                      validation=self.validation, validation_pair=self.validation_pair)


def evaluate_pair(P, split, database: str, query: str, features_dir, baselines_dir, models_dir,
                  scores_dir) -> PairEvaluation:
    """The evaluate stage: every method the registry lists for `P`, scored on the test queries of the pair (database,
    query) and on its validation queries, with block-bootstrap intervals on one plan; a method's scores saved in
    `scores_dir`/<pair> for exactly its identity are taken up (`evaluate_method`)."""
    pair = split.pair(database, query, "test")
    available, unavailable = registry.listed(P)
    ctx, available = registry.load_context(P, available, features_dir, baselines_dir, models_dir, list(split.used()),
                                           split=split)
    note(f"evaluate {pair.name}: {pair.n_queries} test queries, database {len(pair.database)}, {len(available)} methods")
    val_pair = split.validation_pair(database, query)
    ep = P.evaluate
    results = [evaluate_method(m, ctx, pair, ep.recall_at, ep.keep_top, ep.histogram_bins, validation_pair=val_pair,
                               saved=Path(scores_dir) / pair.name) for m in progress(available, desc=pair.name)]
    plan = block_plan(results, pair)
    add_intervals(results, plan, ep.recall_at)
    return PairEvaluation(pair, val_pair, results, unavailable, plan, ctx.weights())


PR_FILE, DISTANCES_FILE = "pr.csv", "distances.csv"  # under reports/plots/<pair>/
PER_QUERY_FILE, VALIDATION_FILE = "per_query.csv", "validation.json"  # under reports/eval/<pair>/


def write_results(pair: EvalPair, results: list[MethodResult], unavailable: list[Method], folder: str | Path,
                  plots_folder: str | Path, metrics_file: str | Path, weights: dict[str, str] | None = None,
                  plan: stats.BlockPlan | None = None, validation: dict | None = None,
                  validation_pair: EvalPair | None = None) -> None:
    """Per pair: `folder`/metrics.json (every number, `weights`: each backbone's weights identity, the
    bootstrap's block `plan`, and where each method's scores were computed), retrievals.csv (top-k per query),
    per_query.csv (per method and query: the rank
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
        # per method, where its scores were computed (machine, commit, date, seconds), as its saved piece records it:
        # the same bytes whether this run computed them or took them up (the notebook shows which)
        "computed": {r.method.name: {k: v for k, v in r.computed.items() if k != "taken up"} for r in results},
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
