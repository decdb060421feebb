"""`rp`: a Gaussian random projection of the flattened, L2-normalised map: the rival that learns nothing."""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from ..retrieval.search import l2_normalise
from .gram import column_blocks, gram_matrix, map_columns, normalise_gram
from .pooling import flat_normalised


@dataclass(frozen=True)
class RandomProjection:
    """A Gaussian random projection of the L2-normalised raw map to `dim` (then L2-normalised again): the
    baseline any compression should beat at equal size. The D x dim matrix is drawn block by block of input
    rows from (`seed`, block), so the same seed always gives the same projection. Held whole (and kept for
    the next call: a pair's database and queries use the same one) when it takes at most `HOLD_BYTES`;
    larger ones (VGG16's 614,400 x 4096 is 10 GB in float32) are drawn again a block at a time at every use,
    so they cost BLOCK x dim floats."""

    dim: int
    seed: int = 0

    BLOCK = 4096
    HOLD_BYTES = 3 * 2**30

    def matrix_block(self, start: int, rows: int) -> torch.Tensor:
        g = torch.Generator().manual_seed(int(np.random.SeedSequence([self.seed, start // self.BLOCK]).generate_state(1)[0]))
        return torch.randn((rows, self.dim), generator=g)  # torch draws normals ~2x faster than numpy

    def project(self, maps: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(flat_normalised(maps).astype(np.float32))
        d = x.shape[1]
        if d * self.dim * 4 <= self.HOLD_BYTES:
            z = x @ _held_matrix(self, d)
        else:
            z = torch.zeros((len(x), self.dim))
            for a in range(0, d, self.BLOCK):
                b = min(a + self.BLOCK, d)
                z += x[:, a:b] @ self.matrix_block(a, b - a)
        return l2_normalise(z.numpy())

    def project_together(self, maps) -> np.ndarray:
        """The projections of every map of `maps` (a MapSet: a pair's database and queries) by one Gaussian
        matrix, sampled exactly in distribution without drawing it: each column of X R is N(0, X X^T), and
        the columns are independent, so X R has the law of L W with L L^T = X X^T (`gram_root`) and W an
        N x dim Gaussian matrix. N^2 (D + dim) work and N x dim normals instead of D x dim of them: far less
        when N < dim (the demo's pairs: 299 maps; 134,400 x 4096 normals took 18 s there). Deterministic for a
        seed, but another draw than `project`'s."""
        return self.sample(gram_root(maps))

    def sample(self, root: torch.Tensor) -> np.ndarray:
        """`project_together` from the maps' `gram_root`, which every projection of the same maps shares."""
        n = len(root)
        g = torch.Generator().manual_seed(int(np.random.SeedSequence([self.seed, n]).generate_state(1)[0]))
        return l2_normalise((root @ torch.randn((n, self.dim), generator=g, dtype=torch.float64)).float().numpy())


def gram_root(maps) -> torch.Tensor:
    """L (N x N, float64) with L L^T = X X^T for the L2-normalised flattened maps X of `maps` (a MapSet), from
    their Gram matrix read a block of columns at a time: what `project_together` samples from."""
    n, d = len(maps), int(np.prod(maps.shape))
    gram = gram_matrix(lambda a, b: map_columns(maps, a, b), n, column_blocks(n, d, 2**29), torch.float64, "projection Gram matrix")
    normalise_gram(gram)
    w, u = torch.linalg.eigh(gram)
    return u * w.clamp(min=0).sqrt()  # root @ root.T == gram


@lru_cache(maxsize=2)  # the evaluation's two projections (one per CAE size) of one backbone
def _held_matrix(rp: RandomProjection, d: int) -> torch.Tensor:
    return torch.cat([rp.matrix_block(a, min(a + rp.BLOCK, d) - a) for a in range(0, d, rp.BLOCK)])
