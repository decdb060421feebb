"""The registry of descriptor methods: the families, one module each, in the order they are listed and tabled.
A new method is one module of this package (a `method.Family` named FAMILY) and one import line here.

Everything outside this package reaches the methods through this module: which a configuration lists, what the
baselines stage fits, the `Context` a method is computed from, its descriptors, and its label and colour.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .context import Context, Sources, pca_path
from .method import Family, Fit, Method, distinct, families, family_of, is_trained, register, slug

# the families, one line each, in the order they are listed and tabled
from .raw import FAMILY as raw  # noqa: F401
from .pooling import FAMILY as pooling  # noqa: F401
from .pca import FAMILY as pca  # noqa: F401
from .projection import FAMILY as projection  # noqa: F401
from .cae import FAMILY as cae  # noqa: F401
from .cae_whiten import FAMILY as cae_whiten  # noqa: F401
from .netvlad import FAMILY as netvlad  # noqa: F401

for _family in [v for v in list(globals().values()) if isinstance(v, Family)]:  # the lines above, in their order
    register(_family)
del _family

__all__ = ["Context", "Fit", "Method", "Sources", "colour", "descriptors", "distinct", "families", "family_of", "fits",
           "is_trained", "kinds", "listed", "load_context", "map_fn", "option", "option_help", "pair_descriptors",
           "pca_path", "slug"]


def listed(P) -> tuple[list[Method], list[Method]]:
    """(available, not available) methods of params `P`: per cached backbone every family's, in registry order,
    then those of families not bound to one backbone (NetVLAD), and what cannot be computed with what it needs."""
    out, missing = [], []
    for bp in P.features.backbones:
        out += [m for f in families() if f.per_backbone for m in f.listed(P, bp.name)]
    out += [m for f in families() if not f.per_backbone for m in f.listed(P, None)]
    missing += [m for f in families() for m in f.unavailable(P)]
    return out, missing


def fits(P, backbone: str) -> list[Fit]:
    """What the baselines stage fits on `backbone`'s training maps, family by family."""
    return [fit for f in families() for fit in f.fits(P, backbone)]


def kinds(where: str | None = None) -> list[str]:
    """Every registered kind or, with `where` (`swept`, `rivals`, `in_pr_figure`), those its family names there."""
    return [k for f in families() for k in f.kinds if where is None or k in getattr(f, where)]


def colour(kind: str, shape: str = "") -> str:
    """A method's colour in every figure: its family's colour for its kind (and shape, for a CAE's c2 variants)."""
    return family_of(kind).colour(kind, shape)


def shade_group(kind: str, shape: str = "") -> str:
    """Which methods share a colour (and are told apart by shades of it)."""
    return family_of(kind).shade_group(kind, shape)


def map_fn(method: Method, ctx: Context) -> Callable[[np.ndarray], np.ndarray]:
    """What turns a batch of backbone maps (N, C, H, W) into the method's (N, dim) float32 descriptors,
    L2-normalised: the one definition the evaluation and `caevpr describe` both use."""
    return method.family.map_fn(method, ctx)


def descriptors(method: Method, ctx: Context, traversal):
    """The method's descriptors of a traversal's images."""
    return method.family.of_traversal(method, ctx, traversal)


def pair_descriptors(method: Method, ctx: Context, pair):
    """(database, queries) descriptors of an evaluation pair."""
    return method.family.pair_descriptors(method, ctx, pair)


def load_context(P, available: list[Method], features_dir, baselines_dir, models_dir, store_names,
                 split=None) -> tuple[Context, list[Method]]:
    """Open what the methods need; returns the context and the methods with their actual dimensions (a PCA
    fitted on fewer training maps than asked has as many components as maps), each descriptor once (`distinct`)."""
    from pathlib import Path

    from ..store.features import open_stores

    ctx = Context(stores={}, gem_p=P.evaluate.gem_p, chunk=P.evaluate.chunk)
    sources = Sources(P, Path(baselines_dir), Path(models_dir), split, list(available))
    out = []
    for m in available:
        if m.backbone not in ctx.stores:
            bp = next(b for b in P.features.backbones if b.name == m.backbone)
            ctx.stores[m.backbone] = open_stores(features_dir, bp, P.features, store_names)
        out.append(m.family.load(m, ctx, sources))
    return ctx, distinct(out)


def option_help() -> str:
    """The spellings `caevpr describe --method` accepts, for its help and its errors."""
    return ", ".join(o for f in families() for o in f.options)


def option(text: str, card) -> Method:
    """The method `caevpr describe --method text` names for a model card's backbone."""
    for f in families():
        m = f.parse_option(text, card)
        if m is not None:
            return m
    raise ValueError(f"--method {text!r}: choose {option_help()}")
