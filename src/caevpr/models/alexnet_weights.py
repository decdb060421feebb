"""The paper's AlexNet conv1-conv5 weights from the files they are released in, as a state dict for a trunk.

- A folder of per-layer, per-group `.npy` arrays (the University of Guelph Theano AlexNet,
  `W_0_65.npy`, `W0_1_65.npy`, ...: layout (in, kh, kw, out), trained with true convolution, so every
  kernel is flipped for PyTorch's cross-correlation) and its `img_mean.npy`.
- A MatConvNet model file (`imagenet-matconvnet-alex.mat`, `imagenet-caffe-alex.mat`; SimpleNN layout read
  with scipy.io): filters (kh, kw, in/groups, out), correlation as in PyTorch (no flip), and its
  `averageImage`. The layer types and LRN settings up to conv5 must be those of the trunk they load into.

Both give the weights' mean (RGB, 0..255) for the preprocessing and an identity with their SHA-256.
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..run.atomic import file_digest

MEAN_FILE = "img_mean.npy"
SUMS_FILE = "SHA256SUMS"


class WeightsFileError(RuntimeError):
    """A weights file or folder that is incomplete, unreadable or does not fit the trunk: names the file."""


@dataclass(frozen=True)
class Loaded:
    """What a weights file gives: the trunk's state dict, the input mean it was trained with, its identity."""

    state: dict[str, torch.Tensor]
    mean: tuple[float, float, float] | None  # RGB, 0..255; None: the file has none
    identity: str


def _convs(trunk: nn.Module) -> list[tuple[str, nn.Conv2d]]:
    """The trunk's convolutions in order, with their state-dict prefixes (conv1 ... conv5)."""
    return [(name, m) for name, m in trunk.named_modules() if isinstance(m, nn.Conv2d)]


def layer_kinds(trunk: nn.Module) -> list[str]:
    """The trunk's layer sequence as conv / relu / pool / lrn, the names MatConvNet's layer types map to."""
    kinds = {nn.Conv2d: "conv", nn.ReLU: "relu", nn.MaxPool2d: "pool", nn.LocalResponseNorm: "lrn"}
    return [kinds[type(m)] for m in trunk.modules() if type(m) in kinds]


# ---------------------------------------------------------------- the uoguelph release (.npy per layer and group)

def _epoch(folder: Path) -> str:
    epochs = sorted({m[1] for p in folder.glob("W*_*.npy") if (m := re.fullmatch(r"W\d?_\d+_(\d+)\.npy", p.name))})
    if len(epochs) != 1:
        raise WeightsFileError(
            f"{folder}: expected the released arrays of one epoch (W_0_<epoch>.npy, W0_1_<epoch>.npy, ...), found "
            f"{'epochs ' + ', '.join(epochs) if epochs else 'none'}; give the folder as released (parameters_releasing)")
    return epochs[0]


def _check_sums(folder: Path, used: list[Path]) -> None:
    """Where the folder lists SHA256SUMS, every file used must match it (a damaged download stops here)."""
    sums = folder / SUMS_FILE
    if not sums.is_file():
        return
    listed = {}
    for line in sums.read_text().splitlines():
        if line.strip():
            digest, name = line.split(maxsplit=1)
            listed[name.strip().lstrip("*")] = digest
    for p in used:
        want = listed.get(p.name)
        if want and file_digest(p) != want:
            raise WeightsFileError(f"{p}: SHA-256 differs from {sums}; the file is damaged, download it again")


def _npy(path: Path, shape: tuple[int, ...], what: str) -> np.ndarray:
    if not path.is_file():
        raise WeightsFileError(f"{path} not found ({what}, shape {shape}); the folder must hold every released array")
    try:
        a = np.load(path)
    except Exception as err:
        raise WeightsFileError(f"{path}: cannot be read as a .npy array ({err})") from None
    if a.shape != shape:
        raise WeightsFileError(f"{path}: shape {a.shape}, expected {shape} ({what})")
    return a.astype(np.float32)


def read_uoguelph(folder: Path, trunk: nn.Module) -> Loaded:
    """Conv1-conv5 of the Theano AlexNet release in `folder`: each group's (in, kh, kw, out) array transposed to
    (out, in, kh, kw) and flipped in both spatial axes (trained with true convolution), groups concatenated in
    order along the outputs; the mean image's per-channel mean (RGB)."""
    epoch = _epoch(folder)
    state, used = {}, []
    for layer, (prefix, conv) in enumerate(_convs(trunk)):
        g, (out, cin, kh, kw) = conv.groups, conv.weight.shape
        names = [f"_{layer}"] if g == 1 else [f"{i}_{layer}" for i in range(g)]
        ws, bs = [], []
        for i, n in enumerate(names):
            what = f"conv{layer + 1}" + (f", group {i + 1} of {g}" if g > 1 else "") + ", (in, kh, kw, out)"
            wp, bp = folder / f"W{n}_{epoch}.npy", folder / f"b{n}_{epoch}.npy"
            w = _npy(wp, (cin, kh, kw, out // g), what)
            ws.append(np.ascontiguousarray(w.transpose(3, 0, 1, 2)[:, :, ::-1, ::-1]))
            bs.append(_npy(bp, (out // g,), f"conv{layer + 1} bias" + (f", group {i + 1}" if g > 1 else "")))
            used += [wp, bp]
        state[f"{prefix}.weight"] = torch.from_numpy(np.concatenate(ws))
        state[f"{prefix}.bias"] = torch.from_numpy(np.concatenate(bs))
    mean_image = folder / MEAN_FILE
    if not mean_image.is_file():
        raise WeightsFileError(f"{mean_image} not found: the training mean image (3, H, W), RGB, 0..255")
    m = np.load(mean_image)
    if m.ndim != 3 or m.shape[0] != 3:
        raise WeightsFileError(f"{mean_image}: shape {m.shape}, expected (3, H, W) (RGB mean image)")
    used.append(mean_image)
    _check_sums(folder, used)
    digest = hashlib.sha256("".join(f"{file_digest(p)}  {p.name}\n" for p in sorted(used)).encode()).hexdigest()
    mean = tuple(round(float(v), 4) for v in m.reshape(3, -1).mean(axis=1))
    return Loaded(state, mean, f"folder:{folder.name}:sha256={digest[:16]}")


# ---------------------------------------------------------------- MatConvNet SimpleNN (.mat)

def _field(s, *names):
    for n in names:
        if hasattr(s, n):
            return getattr(s, n)
    return None


def read_matconvnet(path: Path, trunk: nn.Module) -> Loaded:
    """Conv1-conv5 of a MatConvNet SimpleNN model (`net.layers`; filters (kh, kw, in/groups, out), used as
    they are: MatConvNet and Caffe correlate like PyTorch) and the per-channel mean of its averageImage."""
    import scipy.io

    try:
        net = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    except Exception as err:
        raise WeightsFileError(f"{path}: cannot be read as a MATLAB (v5/v7) file ({err}); re-save it with save(..., '-v7')") from None
    layers = net.get("layers")
    if layers is None:
        raise WeightsFileError(f"{path}: no `layers` variable: not a MatConvNet SimpleNN model (DagNN files: "
                               f"convert with dagnn.DagNN.loadobj and save the SimpleNN form)")
    kinds = _matconvnet_trunk(path, list(np.atleast_1d(layers)), trunk)
    state = {}
    for i, ((prefix, conv), layer) in enumerate(zip(_convs(trunk), [x for x, k in kinds if k == "conv"])):
        state[f"{prefix}.weight"], state[f"{prefix}.bias"] = _matconvnet_conv(path, layer, conv, i)
    return Loaded(state, _matconvnet_mean(path, net), f"file:{path.name}:sha256={file_digest(path)[:16]}")


def _matconvnet_trunk(path: Path, layers: list, trunk: nn.Module) -> list[tuple[object, str]]:
    """The file's layers up to the backbone's last conv with their kinds, checked against the backbone's order
    (conv, relu, pool, lrn) and its LRN parameters."""
    kinds = {"conv": "conv", "relu": "relu", "pool": "pool", "lrn": "lrn", "normalize": "lrn"}
    want, n_convs = layer_kinds(trunk), len(_convs(trunk))
    got = []
    for layer in layers:
        got.append((layer, kinds.get(str(_field(layer, "type")), str(_field(layer, "type")))))
        if sum(k == "conv" for _, k in got) == n_convs:
            break
    if [k for _, k in got] != want:
        raise WeightsFileError(
            f"{path}: layers up to conv5 are {' '.join(k for _, k in got)}, the backbone's are {' '.join(want)}; "
            f"alexnet_matconvnet is the Caffe order (LRN, then pool), alexnet_caffenet pool, then LRN")
    lrn_torch = [m for m in trunk.modules() if isinstance(m, nn.LocalResponseNorm)]
    for m, layer in zip(lrn_torch, [x for x, k in got if k == "lrn"]):
        n, kappa, alpha, beta = np.asarray(_field(layer, "param"), dtype=float).ravel()[:4]
        # MatConvNet: x / (kappa + alpha * sum x^2)^beta; PyTorch divides its alpha by the size
        if (n, kappa, beta) != (m.size, m.k, m.beta) or not np.isclose(alpha * n, m.alpha):
            raise WeightsFileError(f"{path}: LRN {_field(layer, 'name')} has [N kappa alpha beta] = "
                                   f"{[n, kappa, alpha, beta]}, the backbone's is {[m.size, m.k, m.alpha / m.size, m.beta]}")
    return got


def _matconvnet_conv(path: Path, layer, conv: nn.Conv2d, i: int) -> tuple[torch.Tensor, torch.Tensor]:
    """One conv layer's filters, as PyTorch's (out, in/groups, kh, kw), and biases, checked against `conv`."""
    weights = _field(layer, "weights")
    f, b = (weights[0], weights[1]) if weights is not None else (_field(layer, "filters"), _field(layer, "biases"))
    out, cin, kh, kw = conv.weight.shape
    f, b = np.asarray(f, dtype=np.float32), np.asarray(b, dtype=np.float32).ravel()
    if f.shape != (kh, kw, cin, out) or b.shape != (out,):
        raise WeightsFileError(
            f"{path}: layer {_field(layer, 'name')} (conv{i + 1}) has filters {f.shape} and biases {b.shape}, "
            f"expected {(kh, kw, cin, out)} (kh, kw, in/groups, out) and ({out},)")
    return torch.from_numpy(np.ascontiguousarray(f.transpose(3, 2, 0, 1))), torch.from_numpy(b)


def _matconvnet_mean(path: Path, net: dict) -> tuple[float, float, float] | None:
    """The per-channel mean of the model's averageImage (meta.normalization or, older, normalization); None
    where the file has none."""
    norm = _field(_field(net["meta"], "normalization"), "averageImage") if "meta" in net else None
    if norm is None and "normalization" in net:
        norm = _field(net["normalization"], "averageImage")
    if norm is None:
        return None
    avg = np.asarray(norm, dtype=float)
    if avg.shape[-1] != 3:
        raise WeightsFileError(f"{path}: averageImage has shape {avg.shape}, expected (3,) or (H, W, 3)")
    return tuple(round(float(v), 4) for v in avg.reshape(-1, 3).mean(axis=0))
