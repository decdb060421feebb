"""`raw`: the backbone map itself, flattened and L2-normalised (the paper's AlexNet and VGG16 rows)."""
from __future__ import annotations

import numpy as np

from ..models.backbones import output_shape
from ..models.pooling import flat_normalised
from ..retrieval import search
from .method import Family, Method


class Raw(Family):
    kinds = {"raw": "raw"}
    colours = {"raw": "black"}
    in_pr_figure = ("raw",)
    options = {"raw": "the flattened map"}

    def listed(self, P, backbone):
        c, h, w = output_shape(backbone, P.features.height, P.features.width)
        return [Method("raw", backbone, c * h * w)] if P.evaluate.raw else []

    def map_fn(self, m, ctx):
        return lambda maps: flat_normalised(maps).astype(np.float32)

    def descriptors(self, m, ctx, store, rows, traversal):
        return search.RawMaps(store, rows)  # read from the store as needed: never the whole map set in memory


FAMILY = Raw()
