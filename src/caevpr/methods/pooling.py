"""`gem`, `max`, `avg`: global pooling of the backbone map over H x W (C-d), the baselines the paper discusses."""
from __future__ import annotations

from ..models.backbones import output_shape
from ..models.pooling import POOLINGS, pool
from .method import Family, Method


class Pooling(Family):
    kinds = {"gem": "GeM", "max": "max-pool", "avg": "avg-pool"}
    colours = {"gem": "tab:brown", "max": "tab:gray", "avg": "tab:olive"}
    in_pr_figure = ("gem",)
    options = {k: f"{name} of the map" for k, name in kinds.items()}
    assert tuple(kinds) == POOLINGS

    def listed(self, P, backbone):
        c, _, _ = output_shape(backbone, P.features.height, P.features.width)
        return [Method(k, backbone, c) for k in P.evaluate.pooling]

    def map_fn(self, m, ctx):
        return lambda maps: pool(maps, m.kind, ctx.gem_p)


FAMILY = Pooling()
