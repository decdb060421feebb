"""NetVLAD (Arandjelovic et al.) on cached VGG16 conv5_3 maps, with the weights of a Pitts30k checkpoint.

The paper's NetVLAD row: 64 clusters on VGG16's 512-channel map, PCA-whitened to 4096-d. The aggregation
weights (cluster centroids and the 1x1 soft-assignment convolution) are read from the checkpoint (keys
ending in `net_vlad.centroids` and `net_vlad.conv.weight`, as in OpenIBL's); the PCA-whitening is fitted on
training-region descriptors by the baselines stage.
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from .backbones import WeightsError, read_checkpoint


class NetVLAD(nn.Module):
    """Soft-assign each local feature to K clusters and sum its residuals to the centroids."""

    def __init__(self, clusters: int = 64, dim: int = 512, bias: bool = False, normalize_input: bool = True):
        super().__init__()
        self.conv = nn.Conv2d(dim, clusters, kernel_size=1, bias=bias)
        self.centroids = nn.Parameter(torch.zeros(clusters, dim))
        self.normalize_input = normalize_input

    @torch.no_grad()
    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) -> (N, K * C): intra-normalised per cluster, then L2-normalised."""
        x = F.normalize(maps, dim=1) if self.normalize_input else maps
        assign = F.softmax(self.conv(x).flatten(2), dim=1)  # (N, K, HW)
        x = x.flatten(2)  # (N, C, HW)
        vlad = torch.einsum("nkp,ncp->nkc", assign, x) - assign.sum(2).unsqueeze(2) * self.centroids
        return F.normalize(F.normalize(vlad, dim=2).flatten(1), dim=1)


def load_netvlad(path: str | Path) -> NetVLAD:
    """The NetVLAD layer of a checkpoint; WeightsError names the file and the keys it lacks."""
    state = read_checkpoint(Path(path))

    def find(suffix: str):
        keys = [k for k in state if k.endswith(suffix)]
        return state[keys[0]] if len(keys) == 1 else None

    centroids = find("vlad.centroids")
    weight = find("vlad.conv.weight")
    if centroids is None or weight is None:
        raise WeightsError(
            f"weights file {path} has no NetVLAD layer (keys ending in net_vlad.centroids and net_vlad.conv.weight); "
            f"give a NetVLAD checkpoint such as OpenIBL's Pitts30k vgg16_netvlad"
        )
    bias = find("vlad.conv.bias")
    layer = NetVLAD(clusters=centroids.shape[0], dim=centroids.shape[1], bias=bias is not None)
    layer.centroids.data.copy_(centroids)
    layer.conv.weight.data.copy_(weight.reshape(layer.conv.weight.shape))
    if bias is not None:
        layer.conv.bias.data.copy_(bias)
    return layer.eval()
