"""The descriptors the CAE is compared with, computed from the same cached backbone maps.

`raw`: the whole map flattened and L2-normalised (the paper's AlexNet/VGG16 rows); `gem`, `max`, `avg`:
global pooling of the map over H x W (C-d); `pca` / `pca_whiten` / `pca_whiten_reg`: the raw map projected onto
principal components fitted on training-region maps only (whitened by the sample eigenvalues, or by eigenvalues
shrunk towards their mean: `oas_shrinkage`) (an exact PCA through the N x N Gram matrix of the N training
maps, streamed a block of columns at a time, so memory is bounded by N, not by the maps' dimension);
`rp`: a Gaussian random projection; `netvlad`: available only with a Pitts30k NetVLAD checkpoint.
"""
from __future__ import annotations

import os
import shutil
import struct
import time
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch

from .io import atomic_write
from .methods import NETVLAD_DIM, listed, pca_dimensions, pca_path
from .progress import note, progress
from .retrieval import l2_normalise

POOLINGS = ("gem", "max", "avg")
PCA_KINDS = ("pca", "pca_whiten", "pca_whiten_reg")  # plain, whitened, whitened with OAS-shrunk eigenvalues


def pool(maps: np.ndarray, how: str, p: float = 3.0) -> np.ndarray:
    """(N, C, H, W) maps -> (N, C) pooled descriptors, L2-normalised. GeM clamps at 1e-6 first (Radenovic
    et al.): the maps are taken before the ReLU, so their negative values carry no GeM response."""
    x = torch.from_numpy(np.asarray(maps, dtype=np.float32))
    if how == "max":
        d = x.amax(dim=(2, 3))
    elif how == "avg":
        d = x.mean(dim=(2, 3))
    elif how == "gem":
        d = x.clamp(min=1e-6).pow(p).mean(dim=(2, 3)).pow(1.0 / p)
    else:
        raise ValueError(f"pooling must be one of {POOLINGS}, got {how!r}")
    return torch.nn.functional.normalize(d, dim=1).numpy()


def _flat_normalised(maps: np.ndarray) -> np.ndarray:
    return l2_normalise(np.asarray(maps).reshape(len(maps), -1))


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
        return (_flat_normalised(maps) - self.mean) @ self.components.T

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
        x = torch.from_numpy(_flat_normalised(maps).astype(np.float32))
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
        the columns are independent, so X R has the law of L W with L L^T = X X^T (from the N x N Gram
        matrix, read a block of columns at a time) and W an N x dim Gaussian matrix. N^2 (D + dim) work
        and N x dim normals instead of D x dim of them: far less when N < dim (the demo's pairs: 299 maps;
        134,400 x 4096 normals took 18 s there). Deterministic for a seed, but another draw than `project`'s."""
        n, d = len(maps), int(np.prod(maps.shape))
        gram = _gram(lambda a, b: _map_columns(maps, a, b), n, _blocks(n, d, 2**29), torch.float64, "projection Gram matrix")
        _normalise(gram)
        w, u = torch.linalg.eigh(gram)
        root = u * w.clamp(min=0).sqrt()  # root @ root.T == gram
        g = torch.Generator().manual_seed(int(np.random.SeedSequence([self.seed, n]).generate_state(1)[0]))
        return l2_normalise((root @ torch.randn((n, self.dim), generator=g, dtype=torch.float64)).float().numpy())


@lru_cache(maxsize=2)  # the evaluation's two projections (one per CAE size) of one backbone
def _held_matrix(rp: RandomProjection, d: int) -> torch.Tensor:
    return torch.cat([rp.matrix_block(a, min(a + rp.BLOCK, d) - a) for a in range(0, d, rp.BLOCK)])


def pca_rank(n: int) -> int:
    """The most components a PCA of n samples has: their centred matrix has rank at most n - 1."""
    return max(n - 1, 1)


Columns = Callable[[int, int], np.ndarray]  # (a, b) -> the (N, b - a) float32 columns a..b of the flattened maps


def _map_columns(maps, a: int, b: int) -> np.ndarray:
    """float32 columns a..b of every flattened map of a MapSet, (N, b - a), in sample order."""
    out = np.empty((len(maps), b - a), dtype=np.float32)
    for s, store in enumerate(maps.stores):
        sel = np.flatnonzero(maps.which == s)
        out[sel] = store.read_columns(maps.rows[sel], a, b)
    return out


def _column_source(maps, transform) -> tuple[Columns, int, int]:
    """(columns, N, D) of the training samples: read from the stores a block of columns at a time, or, with
    a `transform` (NetVLAD), computed once and held in memory (N x its dimension)."""
    n = len(maps)
    if transform is None:
        return (lambda a, b: _map_columns(maps, a, b)), n, int(np.prod(maps.shape))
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


def _blocks(n: int, d: int, block_bytes: int) -> list[tuple[int, int]]:
    """Column ranges of at most `block_bytes` of float32 for n rows."""
    width = int(max(1, min(d, block_bytes // (4 * n))))
    return [(a, min(a + width, d)) for a in range(0, d, width)]


def _gram(columns: Columns, n: int, blocks, dtype, desc: str = "PCA Gram matrix") -> torch.Tensor:
    """X X^T of the (N, D) matrix read a block of columns at a time (each block's product in float32)."""
    gram = torch.zeros((n, n), dtype=dtype)
    for a, b in progress(blocks, desc=desc, leave=False, disable=len(blocks) == 1):
        x = torch.from_numpy(np.ascontiguousarray(columns(a, b), dtype=np.float32))
        gram += (x @ x.T).to(dtype)
    return gram


def _normalise(gram: torch.Tensor) -> torch.Tensor:
    """In place: the Gram matrix of the rows L2-normalised. Returns the rows' norms."""
    norms = gram.diagonal().sqrt().clamp(min=1e-12)
    gram /= norms[:, None]
    gram /= norms[None, :]
    return norms


def _centre(gram: torch.Tensor) -> None:
    """In place: the Gram matrix of the rows centred, (I - 11^T/N) G (I - 11^T/N)."""
    centre = gram.mean(dim=1)
    gram -= centre[:, None]
    gram -= centre[None, :]
    gram += centre.mean()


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
    blocks = _blocks(n, d, block_bytes)
    gram = _gram(columns, n, blocks, torch.float64 if n <= exact_up_to else torch.float32)
    norms = _normalise(gram)
    _centre(gram)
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


WHITENING = "whitening.npz"  # in a c1 CAE's model folder: the PCA of its codes of the training maps


def code_whitening(model, maps, folder: str | Path) -> PCAModel:
    """The PCA of a trained CAE's descriptors of the training maps `maps`, to as many components as its dimension
    (capped at the rank): what "OursA + whitening" projects with, at the CAE's dimension and, by its first components,
    at 1024. Made by the train stage and saved in the CAE's folder beside a record of the weights and maps it was
    made from, so that each evaluate stage loads it rather than describing every training map again; a saved one
    made from the same weights and maps is taken up as it is."""
    import json

    from .io import file_digest
    from .train import LAST

    folder = Path(folder)
    made_from = {"weights": file_digest(folder / LAST), "maps": maps.fingerprint(), "dim": model.dim}
    record = folder / "whitening.json"
    if (folder / WHITENING).is_file() and record.is_file() and json.loads(record.read_text()) == made_from:
        return PCAModel.load(folder / WHITENING)
    device = next(model.parameters()).device
    pca = fit_pca(maps, model.dim, out=folder / WHITENING,
                  transform=lambda m: model.describe(torch.from_numpy(m).float().to(device)).cpu().numpy())
    with atomic_write(record) as tmp:
        Path(tmp).write_text(json.dumps(made_from))
    return pca


def fit_all(P, split, features_dir: str | Path, out: str | Path) -> "pd.DataFrame":
    """The baselines stage: a PCA per cached backbone and per `evaluate.pca_dims`, fitted on the training
    region's maps (never validation or test), saved as `<out>/<backbone>/pca-<dim>.npz`."""
    import pandas as pd

    from .features import open_stores
    from .train import region_set

    rows = []
    with_netvlad = any(m.kind == "netvlad" for m in listed(P)[0])
    for bp in P.features.backbones:
        stores = open_stores(features_dir, bp, P.features, list(split.used()))
        maps = region_set(split, stores, "train")
        fits = [(dim, f"pca-{dim}", None) for dim in pca_dimensions(P, bp.name)]
        if with_netvlad and bp.name == "vgg16":
            from .netvlad import load_netvlad

            layer = load_netvlad(P.evaluate.netvlad)
            fits.append((NETVLAD_DIM, f"netvlad-pca-{NETVLAD_DIM}", lambda m: layer(torch.from_numpy(m).float()).numpy()))
        fitted = {}  # dimensions asked for above the rank of the training maps are all capped to it: fit it once
        for dim, name, transform in fits:
            key, path = (min(dim, pca_rank(len(maps))), transform is None), pca_path(out, bp.name, name)
            started = time.perf_counter()
            if key in fitted:
                with atomic_write(path) as tmp:
                    shutil.copyfile(fitted[key][1], tmp)
            else:
                fitted[key] = (fit_pca(maps, dim, out=path, transform=transform), path)
            pca = fitted[key][0]
            note(f"baselines {bp.name}: {name} fitted, {pca.dim} components of {len(maps)} training maps "
                 f"({time.perf_counter() - started:.0f} s)")
            rows.append({"backbone": bp.name, "fit": name, "asked": dim, "components": pca.dim, "training maps": len(maps),
                         "input dimension": pca.components.shape[1],
                         "variance of the first component": float(pca.explained_variance[0])})
    return pd.DataFrame(rows)
