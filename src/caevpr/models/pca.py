"""The PCA rivals of the CAE, fitted on the same cached backbone maps: `pca` / `pca_whiten` / `pca_whiten_reg`,
the raw map projected onto principal components fitted on training-region maps only (whitened by the sample
eigenvalues, or by eigenvalues shrunk towards their mean: `oas_shrinkage`). An exact PCA through the N x N Gram
matrix of the N training maps (`gram`), so memory is bounded by N, not by the maps' dimension; saved as an
.npz whose components are memory-mapped when read back.
"""
from __future__ import annotations

import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from ..retrieval.search import l2_normalise
from ..run.atomic import atomic_write
from ..run.progress import progress
from .gram import Columns, centre_gram, column_blocks, gram_matrix, map_columns, normalise_gram
from .pooling import flat_normalised

PCA_KINDS = ("pca", "pca_whiten", "pca_whiten_reg")  # plain, whitened, whitened with OAS-shrunk eigenvalues


def oas_shrinkage(eigenvalues: np.ndarray, samples: int) -> float:
    """The Oracle Approximating Shrinkage coefficient (Chen, Wiesel, Eldar & Hero, IEEE TSP 2010) of the covariance
    of `samples` vectors whose sample covariance has these eigenvalues, as scikit-learn's `sklearn.covariance.oas`
    computes it: the estimate (1 - s) S + s mu I (mu: the mean eigenvalue) that minimises the expected squared
    error under a Gaussian model, with nothing to tune. Here S is the covariance of the PCA codes, so it is
    diagonal and the shrinkage needs only its eigenvalues."""
    lam = np.asarray(eigenvalues, dtype=np.float64)
    p = len(lam)
    mu = lam.sum() / p
    alpha = (lam ** 2).sum() / p ** 2  # mean of the squared entries of the (diagonal) covariance
    den = (samples + 1) * (alpha - mu ** 2 / p)
    return 1.0 if den == 0 else float(min((alpha + mu ** 2) / den, 1.0))


@dataclass(frozen=True)
class PCAModel:
    """Principal components of L2-normalised raw maps (fitted on `samples` training maps), applied without
    whitening, with it (each component divided by its standard deviation), or with the regularised whitening
    (`shrunk=True`: by the OAS-shrunk standard deviations, `oas_shrinkage`); projections are L2-normalised
    again. Plain whitening at full rank divides by the smallest sample eigenvalues, noise of N maps in a
    272,384-d space, and collapses (Nordland R@1 0.028); shrinking them towards their mean bounds their weight."""

    mean: np.ndarray  # (D,)
    components: np.ndarray  # (k, D)
    explained_variance: np.ndarray  # (k,)
    samples: int = 0  # training maps fitted on (0: not saved, in files written before the regularised whitening)

    @property
    def dim(self) -> int:
        return len(self.components)

    def truncated(self, k: int) -> "PCAModel":
        """The first k components: what a fit to k components gives (the exact solver's eigenvectors are nested)."""
        return PCAModel(self.mean, self.components[:k], self.explained_variance[:k], self.samples)

    def shrunk_variance(self) -> np.ndarray:
        if self.samples < 2:
            raise ValueError("this PCA file was written without its number of training maps; refit it (dvc repro baselines)")
        s = oas_shrinkage(self.explained_variance, self.samples)
        return (1 - s) * self.explained_variance + s * self.explained_variance.mean()

    def codes(self, maps: np.ndarray) -> np.ndarray:
        """The maps' coordinates on the components (centred, not yet whitened or normalised)."""
        return (flat_normalised(maps) - self.mean) @ self.components.T

    def scale(self, z: np.ndarray, whiten: bool, shrunk: bool = False) -> np.ndarray:
        """Codes to descriptors: whitened (by the sample or the OAS-shrunk variances) or not, then L2-normalised."""
        if whiten:
            z = z / np.sqrt((self.shrunk_variance() if shrunk else self.explained_variance) + 1e-9)
        return l2_normalise(z)

    def project(self, maps: np.ndarray, whiten: bool, shrunk: bool = False) -> np.ndarray:
        return self.scale(self.codes(maps), whiten, shrunk)

    def save(self, path: str | Path) -> None:
        _save_npz(path, self.mean, self.explained_variance, iter([self.components.T]), self.components.T.shape, self.samples)

    @classmethod
    def load(cls, path: str | Path) -> "PCAModel":
        with np.load(path) as z:
            samples = int(z["samples"]) if "samples" in z else 0
            if "components" in z:  # written before the components were streamed
                return cls(z["mean"], z["components"], z["explained_variance"], samples)
            mean, explained_variance = z["mean"], z["explained_variance"]
        return cls(mean, _mapped_member(path, "components_t.npy").T, explained_variance, samples)


def _mapped_member(path, name: str) -> np.ndarray:
    """An uncompressed .npy member of an .npz as a read-only memory map (np.load reads members whole; the
    transposed components of a VGG16 PCA are 10 GB)."""
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(name)
    with open(path, "rb") as fh:
        fh.seek(info.header_offset + 26)
        name_len, extra_len = struct.unpack("<HH", fh.read(4))
        fh.seek(info.header_offset + 30 + name_len + extra_len)
        np.lib.format.read_magic(fh)
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        offset = fh.tell()
    return np.memmap(path, dtype=dtype, mode="r", shape=shape, offset=offset, order="F" if fortran else "C")


def _save_npz(path, mean: np.ndarray, explained_variance: np.ndarray, components_t: Iterator[np.ndarray], shape,
              samples: int = 0) -> None:
    """Write a PCA as an .npz (what np.load reads) whose (D, k) `components_t` is streamed in from row blocks, so
    that the whole matrix (10 GB for 4096 components of a VGG16 map) never has to be in memory at once."""
    with atomic_write(path) as tmp, zipfile.ZipFile(tmp, "w", allowZip64=True) as zf:
        with zf.open("components_t.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": "<f4", "fortran_order": False, "shape": tuple(shape)})
            for block in components_t:
                fh.write(np.ascontiguousarray(block, dtype="<f4").tobytes())
        for name, array in (("mean", mean), ("explained_variance", explained_variance)):
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asarray(array, dtype=np.float32))
        with zf.open("samples.npy", "w") as fh:
            np.lib.format.write_array(fh, np.asarray(samples, dtype=np.int64))


def pca_rank(n: int) -> int:
    """The most components a PCA of n samples has: their centred matrix has rank at most n - 1."""
    return max(n - 1, 1)


def _column_source(maps, transform) -> tuple[Columns, int, int]:
    """(columns, N, D) of the training samples: read from the stores a block of columns at a time, or, with
    a `transform` (NetVLAD), computed once and held in memory (N x its dimension)."""
    n = len(maps)
    if transform is None:
        return (lambda a, b: map_columns(maps, a, b)), n, int(np.prod(maps.shape))
    held = np.concatenate([transform(maps.read(np.arange(a, min(a + 256, n))).numpy()).reshape(min(256, n - a), -1)
                           for a in range(0, n, 256)]).astype(np.float32)
    return (lambda a, b: held[:, a:b]), n, held.shape[1]


def _top_eigen(gram: torch.Tensor, k: int, exact_up_to: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The k largest eigenvalues (descending) and eigenvectors of a symmetric N x N matrix: exact (float64
    eigh) up to N = `exact_up_to`; above it a randomized subspace iteration (Halko et al. 2011, 4 power
    steps, k + 64 vectors) in float32, which holds N^2 + 2 N (k + 64) floats instead of eigh's ~4 N^2 doubles."""
    n = len(gram)
    if n <= exact_up_to:
        w, u = torch.linalg.eigh(gram.double())
        return w.flip(0)[:k], u.flip(1)[:, :k]
    g = gram if gram.dtype == torch.float32 else gram.float()
    q = torch.randn((n, min(n, k + 64)), generator=torch.Generator().manual_seed(0))
    for _ in range(5):
        q = torch.linalg.qr(g @ q).Q
    w, v = torch.linalg.eigh((q.T @ g @ q).double())
    return w.flip(0)[:k], (q.double() @ v.flip(1)[:, :k])


def _component_block(columns: Columns, a: int, b: int, inv_norms: torch.Tensor, coefficients: torch.Tensor):
    """Rows a..b of the transposed components, Xc[:, a:b]^T @ coefficients, and the mean of those columns."""
    x = torch.from_numpy(np.ascontiguousarray(columns(a, b), dtype=np.float32)).mul_(inv_norms)
    mu = x.mean(dim=0)
    return (x.sub_(mu).T @ coefficients).numpy(), mu.numpy()


def fit_pca(maps, dim: int, out: str | Path | None = None, transform=None, exact_up_to: int = 8192,
            block_bytes: int = 2**29) -> PCAModel:
    """Exact PCA of the L2-normalised flattened `maps` (a MapSet of training maps; each first turned into a
    descriptor by `transform` if given, e.g. NetVLAD) to `dim` components, capped at the rank (N - 1).

    Through the N x N Gram matrix, since there are far fewer training maps N than dimensions D: one pass
    over blocks of columns sums it, the norms and centring are applied to it, its top eigenvectors U and
    eigenvalues L give the components Xc^T U L^-1/2, made in a second pass a block of columns at a time.
    Memory: the Gram matrix (float64 up to N = `exact_up_to`, then float32) and its eigenvectors (see
    `_top_eigen`), N x k coefficients, a block of N x w columns (at most `block_bytes`) and w x k of the
    components; never N x D. With `out`, the components go to that .npz a block at a time, and the returned
    model reads them memory-mapped; without, they are kept in memory."""
    columns, n, d = _column_source(maps, transform)
    k = min(dim, pca_rank(n))
    blocks = column_blocks(n, d, block_bytes)
    gram = gram_matrix(columns, n, blocks, torch.float64 if n <= exact_up_to else torch.float32)
    norms = normalise_gram(gram)
    centre_gram(gram)
    eigenvalues, u = _top_eigen(gram, k, exact_up_to)
    del gram
    eigenvalues = eigenvalues.clamp(min=1e-12)
    coefficients = (u / eigenvalues.sqrt()).float()  # (N, k): component j = sum_i coefficients[i, j] * centred row i
    del u
    inv_norms = (1.0 / norms).float()[:, None]
    mean = np.empty(d, dtype=np.float32)

    def component_blocks() -> Iterator[np.ndarray]:
        for a, b in progress(blocks, desc=f"PCA-{k} components", leave=False, disable=len(blocks) == 1):
            rows, mean[a:b] = _component_block(columns, a, b, inv_norms, coefficients)
            yield rows

    explained_variance = (eigenvalues / max(n - 1, 1)).float().numpy()
    if out is None:
        components = np.concatenate(list(component_blocks())).T.copy()
        return PCAModel(mean, components, explained_variance, n)
    _save_npz(out, mean, explained_variance, component_blocks(), (d, k), n)
    return PCAModel.load(out)
