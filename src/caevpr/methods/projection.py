"""`rp`: a Gaussian random projection of the flattened, L2-normalised map at every CAE's size (with
`evaluate.equal_dim`): the rival that learns nothing."""
from __future__ import annotations

from ..models.projection import RandomProjection, gram_root
from ..retrieval import search
from . import cae
from .method import Family, Method


class RandomProjections(Family):
    kinds = {"rp": "random projection"}
    colours = {"rp": "tab:purple"}
    together = True
    swept = ("rp",)

    def listed(self, P, backbone):
        if not P.evaluate.equal_dim:
            return []
        return [Method("rp", backbone, d, config=str(d)) for d in sorted({m.dim for m in cae.cae_methods(P, backbone)})]

    def map_fn(self, m, ctx):
        return RandomProjection(m.dim).project

    def pair_descriptors(self, m, ctx, pair):
        """A projection of fewer maps than its dimension is sampled for database and queries at once
        (`RandomProjection.sample`), the same law as one drawn matrix, from the pair's Gram matrix, made once for all
        its projections (`Context.gram_roots`)."""
        from ..store.mapsets import MapSet

        stores = ctx.stores[m.backbone]
        parts = [(stores[t.name], stores[t.name].rows(t.images)) for t in (pair.database, pair.query)]
        if sum(len(r) for _, r in parts) > m.dim:  # then drawing the matrix costs less than the Gram matrix
            return super().pair_descriptors(m, ctx, pair)
        key = (m.backbone, pair.database.name, pair.database.images, pair.query.name, pair.query.images)
        if key not in ctx.gram_roots:  # one pair's at a time: every projection of the pair samples from it
            ctx.gram_roots = {key: gram_root(MapSet.of(parts))}
        z = RandomProjection(m.dim).sample(ctx.gram_roots[key])
        return search.InMemory(z[:len(parts[0][1])]), search.InMemory(z[len(parts[0][1]):])


FAMILY = RandomProjections()
