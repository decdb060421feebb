"""Baselines, per-pair evaluation and the report, on a tiny synthetic world (see test_train)."""
import json

import matplotlib
import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from sklearn.decomposition import PCA

from caevpr.models import pooling
from caevpr.models import pca
from caevpr.models import projection
from caevpr.methods import registry
from caevpr.stages import evaluate
from caevpr.methods import cae as cae_family
from caevpr.methods.pca import pca_dimensions
from caevpr.report import pair_results, paper_figures, tables
from caevpr.retrieval import search
from caevpr.store import mapsets
from caevpr.store import checkpoints
from conftest import ROOT
from test_train import CFG, _params, _run, _world


def by_chunks(store, rows, fn, chunk: int) -> np.ndarray:
    """A method's maps-to-descriptors function over a traversal's rows, `chunk` maps at a time, with no cache."""
    return np.concatenate([fn(store.read(rows[a:a + chunk])) for a in range(0, len(rows), chunk)])


def test_pooling_by_hand():
    maps = np.zeros((1, 2, 2, 2), dtype=np.float32)
    maps[0, 0] = [[1, 3], [0, 0]]  # channel 0
    maps[0, 1] = [[-1, -1], [-1, -1]]  # channel 1: all negative
    assert np.allclose(pooling.pool(maps, "max"), np.array([[3.0, -1.0]]) / np.sqrt(10))
    assert np.allclose(pooling.pool(maps, "avg"), np.array([[1.0, -1.0]]) / np.sqrt(2))
    gem = pooling.pool(maps, "gem", p=3.0)  # negative values clamp to ~0 in GeM
    assert gem[0, 0] == pytest.approx(1.0, abs=1e-6) and abs(gem[0, 1]) < 1e-5
    with pytest.raises(ValueError, match="pooling"):
        pooling.pool(maps, "median")


def test_gram_pca_matches_scikit_learn_pca(tmp_path):
    split, stores = _world(tmp_path)
    maps = mapsets.region_set(split, stores, "train")
    flat = maps.read(np.arange(len(maps))).numpy().reshape(len(maps), -1)
    flat /= np.linalg.norm(flat, axis=1, keepdims=True)
    ref = PCA(n_components=5, svd_solver="full").fit(flat)  # the exact reference (svd_solver "auto" is randomized here)
    d = flat.shape[1]
    # all columns at once; blocks of 7 columns (the last one short); the randomized eigen solver; through a transform
    for kw in ({}, {"block_bytes": 4 * len(maps) * 7}, {"exact_up_to": 4}, {"transform": lambda m: 3 * m}):
        fitted = pca.fit_pca(maps, 5, **kw)
        assert fitted.components.shape == (5, d), kw
        np.testing.assert_allclose(fitted.explained_variance, ref.explained_variance_, rtol=1e-4, err_msg=str(kw))
        # a float32 Gram matrix
        np.testing.assert_allclose(np.abs(fitted.components @ ref.components_.T), np.eye(5), atol=1e-3, err_msg=str(kw))
        np.testing.assert_allclose(fitted.mean, ref.mean_, atol=1e-6, err_msg=str(kw))
    # capped at the rank of the centred training maps (N - 1), every component still of unit length
    full = pca.fit_pca(maps, 500)
    assert full.dim == len(maps) - 1 == pca.pca_rank(len(maps))
    np.testing.assert_allclose(full.components @ full.components.T, np.eye(full.dim), atol=1e-4)
    ref_full = PCA(n_components=len(maps) - 1, svd_solver="full").fit(flat)
    np.testing.assert_allclose(full.explained_variance, ref_full.explained_variance_, rtol=1e-3, atol=1e-9)
    # streamed to a file a block at a time, and read back memory-mapped: the same model
    streamed = pca.fit_pca(maps, 5, out=tmp_path / "p.npz", block_bytes=4 * len(maps) * 7)
    assert isinstance(streamed.components.base, np.memmap) or isinstance(streamed.components, np.memmap)
    np.testing.assert_allclose(streamed.components, fitted.components, atol=1e-6)
    np.testing.assert_allclose(streamed.explained_variance, fitted.explained_variance, rtol=1e-6)
    z = streamed.project(flat.reshape(len(maps), *maps.shape), whiten=True)
    np.testing.assert_allclose(np.linalg.norm(z, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(np.abs(z), np.abs(fitted.project(flat.reshape(len(maps), *maps.shape), whiten=True)), atol=1e-5)
    fitted.save(tmp_path / "q.npz")
    np.testing.assert_array_equal(pca.PCAModel.load(tmp_path / "q.npz").components, fitted.components)


def test_the_regularised_whitening_is_scikit_learns_oas_shrinkage_of_the_pca_codes(tmp_path):
    """pca_whiten_reg divides each PCA code by the OAS-shrunk standard deviation: the shrinkage is the one
    sklearn.covariance.oas computes on the training maps' PCA codes, and at full rank it stays finite where the
    plain whitening's smallest eigenvalues are tiny."""
    from sklearn.covariance import oas

    split, stores = _world(tmp_path)
    maps = mapsets.region_set(split, stores, "train")
    fitted = pca.fit_pca(maps, 500)  # full rank: N - 1 components
    assert fitted.samples == len(maps)
    x = maps.read(np.arange(len(maps))).numpy()
    codes = (pooling.flat_normalised(x) - fitted.mean) @ fitted.components.T
    shrunk_cov, shrinkage = oas(codes)
    assert pca.oas_shrinkage(fitted.explained_variance, fitted.samples) == pytest.approx(shrinkage, rel=1e-4)
    # the codes' covariance is diagonal (PCA), so OAS's estimate is too, with the shrunk variances on it
    np.testing.assert_allclose(np.diag(shrunk_cov) * len(maps) / (len(maps) - 1), fitted.shrunk_variance(), rtol=1e-3)
    z = fitted.project(x, whiten=True, shrunk=True)
    want = codes / np.sqrt(fitted.shrunk_variance() + 1e-9)
    np.testing.assert_allclose(z, want / np.linalg.norm(want, axis=1, keepdims=True), atol=1e-5)
    ratio = fitted.explained_variance.max() / fitted.explained_variance.min()
    assert fitted.shrunk_variance().max() / fitted.shrunk_variance().min() < ratio  # the weights of the smallest components are bounded
    five = pca.fit_pca(maps, 5)  # a whitened CAE's smaller dimensions are the larger fit's first components
    np.testing.assert_allclose(np.abs(fitted.truncated(5).components @ five.components.T), np.eye(5), atol=1e-4)
    np.testing.assert_allclose(fitted.truncated(5).explained_variance, five.explained_variance, rtol=1e-6)
    fitted.save(tmp_path / "r.npz")
    assert pca.PCAModel.load(tmp_path / "r.npz").samples == len(maps)
    with pytest.raises(ValueError, match="refit it"):
        pca.PCAModel(fitted.mean, fitted.components, fitted.explained_variance).project(x, whiten=True, shrunk=True)


def test_randomized_eigen_solver_finds_the_top_eigenpairs():
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.normal(size=(300, 300)))[0]
    spectrum = 0.9 ** np.arange(300)  # a decaying spectrum, as a PCA's is
    gram = torch.from_numpy(basis @ np.diag(spectrum) @ basis.T)
    w, u = pca._top_eigen(gram, 10, exact_up_to=100)
    np.testing.assert_allclose(w.numpy(), spectrum[:10], rtol=1e-6)
    np.testing.assert_allclose(np.abs(u.numpy().T @ basis[:, :10]), np.eye(10), atol=1e-5)


def test_evaluation_and_report_from_saved_results(tmp_path):
    _run(tmp_path, "model", _params(epochs=2))
    split, stores = _world(tmp_path / "again")
    pair = split.pair("day", "night", "test")
    ctx = registry.Context(stores={"synthetic": stores})
    ctx.pcas[("synthetic", 4)] = pca.fit_pca(mapsets.region_set(split, stores, "train"), 4)
    ctx.caes[CFG.name] = checkpoints.load_model(tmp_path / "model" / checkpoints.LAST, stores["day"].shape[1:])
    methods = [registry.Method("raw", "synthetic", 8 * 16 * 12), registry.Method("gem", "synthetic", 8),
               registry.Method("pca_whiten", "synthetic", 4, config="4"), registry.Method("pca_whiten_reg", "synthetic", 4, config="4"),
               registry.Method("cae", "synthetic", 4, config=CFG.name)]
    val_pair = split.validation_pair("day", "night")
    assert val_pair.region == "val" and split.validation_pair("night", "day") is None
    results = [evaluate.evaluate_method(m, ctx, pair, (1, 5, 10), keep=3, bins=20, validation_pair=val_pair) for m in methods]
    raw = results[0]
    assert raw.recall[1] > 0.9  # the synthetic places are easy for the raw map
    assert raw.distances.true_counts.sum() == sum(len(p) for p in pair.positives)
    assert raw.distances.true_counts.sum() + raw.distances.false_counts.sum() == pair.n_queries * len(pair.database)
    missing = [registry.Method("netvlad", "vgg16", 4096, missing="a checkpoint")]
    plan = evaluate.block_plan(results, pair)
    assert plan.window == 3 and plan.block >= 3  # frames +-1: three correct database images per query
    evaluate.add_intervals(results, plan, (1, 5, 10))
    validation = {r.method.name: r.validation for r in results}
    assert all(0 <= v["AP"] <= 1 for v in validation.values())
    for m, r in zip(methods, results):  # the test pair's database descriptors, reused: as if made afresh
        assert r.validation == pytest.approx(evaluate.validate(m, ctx, val_pair, (1, 5, 10)))
    for m in methods[2:4]:  # the PCA codes made once for the PCA kinds: the descriptors map_fn gives, exactly
        made = registry.descriptors(m, ctx, pair.database).values
        direct = by_chunks(stores["day"], stores["day"].rows(pair.database.images), registry.map_fn(m, ctx), ctx.chunk)
        np.testing.assert_array_equal(made, search.l2_normalise(direct))
    evaluate.write_results(pair, results, missing, tmp_path / "eval" / pair.name, tmp_path / "plots" / pair.name,
                    tmp_path / "metrics.json", plan=plan, validation=validation, validation_pair=val_pair)
    pr = pd.read_csv(tmp_path / "plots" / pair.name / evaluate.PR_FILE)  # one file, every method: one chart in dvc plots
    assert list(dict.fromkeys(pr["method"])) == [r.method.curve_label for r in results]
    assert (pr.loc[pr["name"] == "raw synthetic", "precision"].to_numpy() == pytest.approx(raw.pr.precision, abs=1e-5))
    dist = pd.read_csv(tmp_path / "plots" / pair.name / evaluate.DISTANCES_FILE)
    assert dist.loc[dist["name"] == "gem synthetic", "false"].sum() == results[1].distances.false_counts.sum()
    flat = json.loads((tmp_path / "metrics.json").read_text())
    assert flat["raw synthetic"]["R@1"] == pytest.approx(round(raw.recall[1], 4))
    for r in results:  # every R@N and AP with its 95% interval over queries, the same AP as the PR curve's
        assert r.intervals["AP"].value == pytest.approx(r.pr.ap) and r.intervals["R@1"].value == r.recall[1]
        assert all(iv.low <= iv.value <= iv.high for iv in r.intervals.values())
        assert {"R@1 low", "R@1 high", "AP low", "AP high"} <= set(flat[r.method.name])

    loaded = pair_results.load(tmp_path / "eval", tmp_path / "plots", [pair.name])
    assert loaded[pair.name].plan == plan and loaded[pair.name].validation["methods"] == validation
    for r in results:  # the paired tests read every top-1 similarity exactly as float32 computed it
        correct, sim = pair_results.top1(loaded[pair.name], r.method.name)
        assert (correct == r.top1_correct).all() and (sim.astype(np.float32) == r.top1_similarity).all()
    assert loaded[pair.name].distances.groupby("method")["true"].sum()["raw synthetic"] == raw.distances.true_counts.sum()
    t3, t3_md = tables.table3(loaded)
    bounds = [f"{c} {b}" for c in ("AP", "R@1", "R@5", "R@10") for b in ("low", "high")]
    assert list(t3.columns) == ["Dataset", "Method", "AP", "R@1", "R@5", "R@10", *bounds, "note"] and len(t3) == 6
    assert list(t3_md.columns) == ["Dataset", "Method", "AP", "R@1", "R@5", "R@10", "note"]
    iv = raw.intervals["R@1"]
    assert t3_md["R@1"].iloc[0].replace("*", "") == f"{iv.value:.3f} [{iv.low:.3f}, {iv.high:.3f}]"
    assert t3["note"].iloc[-1] == "not available: needs a checkpoint" and t3["AP"].isna().iloc[-1]
    best = t3["R@1"].max()
    assert any(f"**{best:.3f}**" in v for v in t3_md["R@1"])
    assert tables.not_available(loaded)["status"].str.contains("not available: needs a checkpoint").all()
    t2 = tables.table2(loaded, pair.name)
    assert t2[["d1", "d2", "d3", "variant"]].iloc[0].tolist() == [4, 4, 4, "c1"]
    matplotlib.use("Agg", force=True)  # tests only: notebooks keep their inline backend
    fig5 = paper_figures.figure5(loaded, "t")
    bars = [c for c in fig5.axes[0].containers if type(c).__name__ == "ErrorbarContainer"]
    assert len(bars) == 3  # the CAE's and the two PCA-whitenings' AP over their dimensions, with 95% intervals
    for fig in (fig5, paper_figures.figure6(loaded, [m.name for m in methods], "t"),
                paper_figures.figure7(loaded, [m.name for m in methods], "t")):
        assert fig.axes
    # the paper's cells: none has a counterpart unless a pair is declared to be one of the paper's datasets
    vs = tables.paper_vs_run(loaded, {}, {"synthetic": "random"})
    assert len(vs) == 30 * 4 and vs["this run"].isna().all()
    assert vs["note"].str.contains("no pair of this run is").all()
    assert vs.query("dataset == 'Nordland' and method == 'OursV (4096d)' and metric == 'R@1'")["paper"].item() == 0.946
    with pytest.raises(ValueError, match="not in the paper's Table 3"):
        tables.paper_vs_run(loaded, {pair.name: "Oxford"}, {})
    with pytest.raises(FileNotFoundError, match="run dvc repro"):
        pair_results.load(tmp_path / "eval", tmp_path / "plots", ["nope"])


@pytest.mark.parametrize("config", ["params.yaml", "configs/paper.yaml"])
def test_listed_cae_dimensions_are_those_of_the_models(config):
    from caevpr.config import params
    from caevpr.models.backbones import output_shape
    from caevpr.models.cae import CAE, CAEConfig

    P = params.load(ROOT / config)
    available, _ = registry.listed(P)
    caes = [m for m in available if m.kind == "cae"]
    assert len(caes) == len(P.train.backbones) * len(P.train.d3) * len(P.train.variants) * len(P.train.seeds)
    for m in caes[:: max(1, len(caes) // 6)]:
        widths, variant = m.shape.split("_", 1)
        d1, d2, d3 = map(int, widths.split("-"))
        shape = output_shape(m.backbone, P.features.height, P.features.width)
        assert m.dim == CAE(CAEConfig(shape, d1, d2, d3, variant)).dim


def test_pcas_capped_to_the_same_dimension_are_scored_once():
    """configs/paper.yaml asks for PCA to 256, 1024 and 4096; on fewer training maps all three are the same
    PCA, which Table 3 used to list three times."""
    asked = [registry.Method(k, "vgg16", d, config=str(d)) for d in (256, 1024, 4096) for k in ("pca", "pca_whiten")]
    capped = [registry.Method(m.kind, m.backbone, min(m.dim, 200), config=m.config) for m in asked]
    kept = registry.distinct([registry.Method("raw", "vgg16", 9), *capped, registry.Method("cae", "vgg16", 8, config="a"),
                       registry.Method("cae", "vgg16", 8, config="b")])
    assert [(m.kind, m.config, m.dim) for m in kept] == [("raw", "", 9), ("pca", "256", 200), ("pca_whiten", "256", 200),
                                                         ("cae", "a", 8), ("cae", "b", 8)]
    white = [registry.Method("cae_whiten", "vgg16", 547, config=f"vgg16_8-8-8_c1_s43+w{d}") for d in (1024, 4096)]  # both capped
    assert [m.config for m in registry.distinct(white)] == ["vgg16_8-8-8_c1_s43+w1024"]
    assert len(registry.distinct(asked)) == 6  # uncapped, every dimension is its own descriptor


def test_equal_dimension_baselines_fit_pca_at_every_trained_caes_size():
    from caevpr.config import params

    P = params.load("params.yaml")
    dims = pca_dimensions(P, "efficientnet_lite0")
    cae_dims = {m.dim for m in cae_family.cae_methods(P, "efficientnet_lite0")}
    assert cae_dims == {1024, 4096} and cae_dims <= set(dims) and set(P.evaluate.pca_dims) <= set(dims)
    listed = {(m.kind, m.dim) for m in registry.listed(P)[0]}
    assert {("pca", 4096), ("pca_whiten", 4096), ("pca_whiten", 1024)} <= listed
    off = P.model_copy(update={"evaluate": P.evaluate.model_copy(update={"equal_dim": False})})
    assert pca_dimensions(off, "efficientnet_lite0") == P.evaluate.pca_dims


def test_the_random_projection_is_reproducible_and_keeps_similarities():
    rng = np.random.default_rng(0)
    maps = rng.standard_normal((6, 8, 25, 30)).astype(np.float32)  # D = 6000: two blocks
    maps[1] = maps[0] + 0.3 * rng.standard_normal(maps[0].shape)  # a near copy of map 0
    rp = projection.RandomProjection(512)
    z = rp.project(maps)
    assert z.shape == (6, 512) and np.allclose(np.linalg.norm(z, axis=1), 1, atol=1e-5)
    assert np.array_equal(z, projection.RandomProjection(512).project(maps))
    assert not np.allclose(z, projection.RandomProjection(512, seed=1).project(maps))
    streamed = projection.RandomProjection(512)
    object.__setattr__(streamed, "HOLD_BYTES", 0)  # as for a matrix too big to hold: drawn block by block
    assert np.allclose(streamed.project(maps), z, atol=1e-5)
    x = maps.reshape(6, -1)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    assert np.abs(z @ z.T - x @ x.T).max() < 0.15  # Johnson-Lindenstrauss: cosines kept to about 1/sqrt(512)
    from caevpr.config import params

    P = params.load("params.yaml")
    assert {("rp", 1024), ("rp", 4096)} <= {(m.kind, m.dim) for m in registry.listed(P)[0]}


def test_projecting_a_pairs_maps_together_has_the_law_of_one_drawn_gaussian_matrix(tmp_path):
    split, stores = _world(tmp_path)
    maps = mapsets.region_set(split, stores, "train")
    m = maps.read(np.arange(len(maps))).numpy()
    rp = projection.RandomProjection(16)
    z = rp.project_together(maps)
    assert z.shape == (len(maps), 16) and np.allclose(np.linalg.norm(z, axis=1), 1, atol=1e-5)
    assert np.array_equal(z, projection.RandomProjection(16).project_together(maps))  # one draw per seed
    # every pair's projected cosine, averaged over 200 seeds, as with a drawn matrix (each within ~3.5 standard
    # errors, 0.085); sampling with the Gram matrix itself as the root instead of its square root gives 0.5
    drawn = np.mean([(lambda y: y @ y.T)(projection.RandomProjection(16, seed).project(m)) for seed in range(200)], axis=0)
    together = np.mean([(lambda y: y @ y.T)(projection.RandomProjection(16, seed).project_together(maps)) for seed in range(200)], axis=0)
    assert np.abs(drawn - together).max() < 0.15
    # the evaluation projects a pair's database and queries together when they are fewer maps than the dimension
    pair = split.pair("day", "night", "test")
    ctx = registry.Context(stores={"synthetic": stores})
    db, q = evaluate.pair_descriptors(registry.Method("rp", "synthetic", 512, config="512"), ctx, pair)
    assert db.values.shape == (len(pair.database), 512) and q.values.shape == (pair.n_queries, 512)


def test_a_whitened_caes_codes_and_a_pairs_gram_root_are_made_once_and_are_what_each_method_made_alone(tmp_path, monkeypatch):
    """Context.cae_codes: a whitened CAE's traversals are encoded once for the CAE and its whitenings;
    Context.gram_roots: a pair's Gram root is made once for all its random projections. Each method's
    descriptors are still the very bytes it made on its own (the chunks of map_fn; project_together; both
    normalised once more by search.InMemory, as before)."""
    _run(tmp_path, "model", _params(epochs=1))
    split, stores = _world(tmp_path / "again")
    pair = split.pair("day", "night", "test")
    ctx = registry.Context(stores={"synthetic": stores})
    ctx.caes[CFG.name] = checkpoints.load_model(tmp_path / "model" / checkpoints.LAST, stores["day"].shape[1:])
    cae = registry.Method("cae", "synthetic", 4, config=CFG.name)
    fit = pca.fit_pca(mapsets.region_set(split, stores, "train"), 3, transform=registry.map_fn(cae, ctx))
    white = [registry.Method("cae_whiten", "synthetic", d, config=f"{CFG.name}+w{d}") for d in (3, 2)]
    ctx.pcas[("cae", CFG.name)] = fit
    for m in white:
        ctx.pcas[("cae", m.config)] = fit.truncated(m.dim)
    monkeypatch.setattr(cae_family.FAMILY, "chunk", 3)  # several chunks per traversal
    for m in (cae, *white):
        for trav in (pair.database, pair.query):
            store = stores[trav.name]
            alone = by_chunks(store, store.rows(trav.images), registry.map_fn(m, ctx), 3)
            np.testing.assert_array_equal(registry.descriptors(m, ctx, trav).values, search.l2_normalise(alone),
                                          err_msg=f"{m.name} {trav.name}")
    assert sorted(k[1] for k in ctx.cae_codes) == ["day", "night"]  # one encoding per traversal, for three methods
    before = {t.name: registry.descriptors(white[0], ctx, t).values for t in (pair.database, pair.query)}
    monkeypatch.setattr(cae_family, "CAE_CODES_BYTES", 1)  # over its budget the cache keeps the newest only
    ctx.cae_codes.clear()
    for trav in (pair.database, pair.query):
        np.testing.assert_array_equal(registry.descriptors(white[0], ctx, trav).values, before[trav.name])
        assert [k[1] for k in ctx.cae_codes] == [trav.name]
    for dim in (512, 1024):  # more dimensions than the pair has maps: projected together
        db, q = evaluate.pair_descriptors(registry.Method("rp", "synthetic", dim, config=str(dim)), ctx, pair)
        parts = [(stores[t.name], stores[t.name].rows(t.images)) for t in (pair.database, pair.query)]
        alone = projection.RandomProjection(dim).project_together(mapsets.MapSet.of(parts))
        np.testing.assert_array_equal(np.concatenate([db.values, q.values]), search.l2_normalise(alone))
    assert len(ctx.gram_roots) == 1


def test_a_methods_saved_scores_are_taken_up_for_its_identity_only(tmp_path, monkeypatch):
    """store/scores.py: a method scored with `saved` is written there at once and taken up by the next evaluation
    (the same results, not scored again); another CAE's weights or another ground truth scores it afresh, as does
    a piece cut short on disk; a method with no record of what it was made from (NetVLAD) is never saved."""
    from dataclasses import replace

    from caevpr.store import scores

    _run(tmp_path, "model", _params(epochs=1))
    split, stores = _world(tmp_path / "again")
    pair, val_pair = split.pair("day", "night", "test"), split.validation_pair("day", "night")
    ctx = registry.Context(stores={"synthetic": stores})
    maps = mapsets.region_set(split, stores, "train")
    ctx.pcas[("synthetic", 4)] = pca.fit_pca(maps, 4)
    ctx.caes[CFG.name] = checkpoints.load_model(tmp_path / "model" / checkpoints.LAST, stores["day"].shape[1:])
    methods = [registry.Method("raw", "synthetic", 8 * 16 * 12), registry.Method("pca_whiten", "synthetic", 4, config="4"),
               registry.Method("cae", "synthetic", 4, config=CFG.name)]
    ctx.made_from = {"raw synthetic": {}, "pca_whiten synthetic 4": {"training maps": maps.fingerprint(), "asked": 4, "components": 4},
                     methods[2].name: {"weights": scores.weights_digest(ctx.caes[CFG.name])}}
    folder = tmp_path / "scores" / pair.name
    scored = []
    real_score = evaluate._score
    monkeypatch.setattr(evaluate, "_score", lambda m, *a: scored.append(m.name) or real_score(m, *a))
    def run(p=pair):
        return [evaluate.evaluate_method(m, ctx, p, (1, 5), keep=3, bins=20, validation_pair=val_pair, saved=folder) for m in methods]

    first = run()
    assert scored == [m.name for m in methods] and sorted(f.name for f in folder.glob("*.npz")) == sorted(
        scores.key_of(m.name) + ".npz" for m in methods)
    assert not any(r.computed["taken up"] for r in first) and all(r.computed["machine"] for r in first)
    scored.clear()
    again = run()
    assert scored == [] and all(r.computed["taken up"] for r in again)
    for a, b in zip(first, again):  # exactly what was scored: every array and value
        assert a.recall == b.recall and a.validation == b.validation and a.pr.ap == b.pr.ap and a.pr.n_correct == b.pr.n_correct
        for x, y in ((a.first_correct, b.first_correct), (a.pr.precision, b.pr.precision), (a.pr.thresholds, b.pr.thresholds),
                     (a.distances.true_counts, b.distances.true_counts), (a.neighbours.index, b.neighbours.index),
                     (a.neighbours.similarity, b.neighbours.similarity)):
            np.testing.assert_array_equal(x, y)
        assert b.distances.gap == a.distances.gap and b.summary() == a.summary()

    with torch.no_grad():  # another CAE: its record (load_context's weights digest) changes, and so does its piece
        next(ctx.caes[CFG.name].parameters()).add_(0.5)
    ctx.made_from[methods[2].name] = {"weights": scores.weights_digest(ctx.caes[CFG.name])}
    run()
    assert scored == [methods[2].name]
    scored.clear()
    fewer = replace(pair, positives=tuple(p[:1] for p in pair.positives))  # another ground truth: every method again
    run(fewer)
    assert scored == [m.name for m in methods]
    scored.clear()
    piece = scores.path_of(folder, scores.key_of("raw synthetic"))
    piece.write_bytes(piece.read_bytes()[:100])  # cut short: scored again and replaced whole
    run(fewer)
    assert scored == ["raw synthetic"] and scores.load(folder, scores.key_of("raw synthetic"), evaluate.score_identity(
        methods[0], ctx, fewer, (1, 5), 3, 20, val_pair)) is not None
    assert evaluate.score_identity(registry.Method("netvlad", "vgg16", 4096), ctx, pair, (1, 5), 3, 20) is None

def test_every_seed_of_a_configuration_is_its_own_method_of_one_group():
    from caevpr.config import params

    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["train"].update(d3=[32], seeds=[43, 7])
    P = params.parse(raw, "params.yaml")
    caes = [m for m in registry.listed(P)[0] if m.kind == "cae"]
    assert [m.name for m in caes] == ["cae efficientnet_lite0 128-128-32_c1_s43", "cae efficientnet_lite0 128-128-32_c1_s7"]
    assert [m.seed for m in caes] == [43, 7] and {m.group for m in caes} == {"cae efficientnet_lite0 128-128-32_c1"}
    assert {m.label for m in caes} == {"OursE 128-128-32 c1 (1024-d)"} and {m.shape for m in caes} == {"128-128-32_c1"}
    assert pca_dimensions(P, "efficientnet_lite0") == [256, 1024]  # the CAEs' 1024 once


def test_every_c1_cae_is_also_listed_with_its_codes_whitened_at_its_size_and_1024():
    """OursA + whitening (issue 43, beyond the paper): per c1 CAE and seed, its codes PCA-whitened at its own
    dimension and at 1024; grouped over seeds like the CAE, never a c2 one, and off with evaluate.whiten_caes."""
    from caevpr.config import params

    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["train"].update(d3=[32, 128], seeds=[43, 7], variants=["c1", "c2"])
    P = params.parse(raw, "params.yaml")
    white = [m for m in registry.listed(P)[0] if m.kind == "cae_whiten"]
    assert [m.name for m in white] == [f"cae_whiten efficientnet_lite0 128-128-{d3}_c1_s{s}+w{d}"
                                       for d3, s, d in ((32, 43, 1024), (32, 7, 1024), (128, 43, 1024), (128, 43, 4096),
                                                        (128, 7, 1024), (128, 7, 4096))]
    m = white[3]
    assert (m.cae_config, m.seed, m.dim) == ("efficientnet_lite0_128-128-128_c1_s43", 43, 4096)
    assert m.group == "cae_whiten efficientnet_lite0 128-128-128_c1+w4096" and m.shape == "128-128-128_c1+w4096"
    assert m.label == "OursE 128-128-128 c1 + whitening (4096-d)" and m.curve_label.endswith(" seed 43")
    raw["evaluate"]["whiten_caes"] = False
    assert not [m for m in registry.listed(params.parse(raw, "params.yaml"))[0] if m.kind == "cae_whiten"]
