"""`pca`, `pca_whiten`, `pca_whiten_reg`: the backbone map projected by a PCA of the training region's maps, plain,
whitened, and whitened with OAS-shrunk eigenvalues (models.pca.oas_shrinkage); at `evaluate.pca_dims` and, with
`evaluate.equal_dim`, at every trained CAE's dimension: the rivals of exactly the CAE's size."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..models.pca import PCA_KINDS, PCAModel
from ..retrieval import search
from . import cae
from .context import pca_path
from .method import Family, Fit, Method, chunked


def pca_dimensions(P, backbone: str) -> list[int]:
    """The PCA dimensions fitted for `backbone`: `evaluate.pca_dims`, and with `evaluate.equal_dim` also every
    trained CAE's dimension, so that each CAE is compared with PCA and PCA-whitening of exactly its size."""
    dims = set(P.evaluate.pca_dims)
    if P.evaluate.equal_dim:
        dims |= {m.dim for m in cae.cae_methods(P, backbone)}
    return sorted(dims)


def fit_name(dim: int) -> str:
    return f"pca-{dim}"


class PCAs(Family):
    kinds = {"pca": "PCA", "pca_whiten": "PCA-whitened", "pca_whiten_reg": "PCA-whitened, OAS-shrunk"}
    colours = {"pca": "tab:blue", "pca_whiten": "tab:orange", "pca_whiten_reg": "tab:green"}
    swept = rivals = tuple(kinds)
    in_pr_figure = ("pca_whiten", "pca_whiten_reg")
    options = {f"{k}-<dim>": f"{name} to <dim> (a fit of the baselines stage)" for k, name in kinds.items()}
    assert tuple(kinds) == PCA_KINDS

    def listed(self, P, backbone):
        return [Method(k, backbone, d, config=str(d)) for d in pca_dimensions(P, backbone) for k in self.kinds]

    def fits(self, P, backbone):
        return [Fit(d, fit_name(d)) for d in pca_dimensions(P, backbone)]

    def load(self, m, ctx, sources):
        key = (m.backbone, m.dim)
        if key not in ctx.pcas:
            ctx.pcas[key] = PCAModel.load(pca_path(sources.baselines_dir, m.backbone, fit_name(m.dim)))
        maps = sources.training_maps(ctx, m.backbone)
        if maps:
            ctx.made_from[m.name] = {"training maps": maps, "asked": m.dim, "components": ctx.pcas[key].dim}
        return replace(m, dim=ctx.pcas[key].dim)

    @staticmethod
    def _scaling(kind: str) -> tuple[bool, bool]:
        return kind != "pca", kind == "pca_whiten_reg"  # (whiten, shrunk)

    def map_fn(self, m, ctx):
        pca = ctx.pcas[(m.backbone, int(m.config))]
        return lambda maps: pca.project(maps, *self._scaling(m.kind)).astype(np.float32)

    def descriptors(self, m, ctx, store, rows, traversal):
        """Exactly `map_fn`'s projection, made once for the three kinds (they scale the same codes)."""
        pca = ctx.pcas[(m.backbone, int(m.config))]
        key = (m.backbone, int(m.config), traversal.name, traversal.images)
        if key not in ctx.pca_codes:
            ctx.pca_codes = {k: v for k, v in ctx.pca_codes.items() if k[:2] == key[:2]}  # one PCA's codes at a time
            ctx.pca_codes[key] = chunked(store, rows, pca.codes, ctx.chunk)
        return search.InMemory(pca.scale(ctx.pca_codes[key], *self._scaling(m.kind)).astype(np.float32))

    def distinct_key(self, m):
        return m.kind, m.backbone, m.dim

    def parse_option(self, option, card):
        kind, _, dim = option.rpartition("-")
        return Method(kind, card.backbone, int(dim), config=dim) if kind in self.kinds and dim.isdigit() else None

    def prepare(self, m, ctx, cae, baselines_dir):
        path = pca_path(baselines_dir, m.backbone, fit_name(m.dim))
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no fitted PCA for --method {m.kind}-{m.dim}; the baselines stage fits those of "
                                    f"evaluate.pca_dims (dvc repro baselines)")
        ctx.pcas[(m.backbone, m.dim)] = PCAModel.load(path)


FAMILY = PCAs()
