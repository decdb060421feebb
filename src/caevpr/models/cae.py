"""The convolutional autoencoder (CAE) of the paper, for any backbone grid.

h(F): layer normalisation of each image's whole map over C x H x W, without affine parameters. Encoder:
three blocks of Conv2d, BatchNorm2d and PReLU (padding 0) with d1, d2, d3 channels; decoder: three blocks of
ConvTranspose2d, BatchNorm2d and PReLU back to the input shape, the transposed convolutions' output_padding
worked out per layer so any grid is reproduced exactly. The descriptor is the encoder output flattened in
C, H, W order and L2-normalised (d3 x 4 x 8 = 32 d3 values on the paper's grids).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

# kernel (h, w) and stride of the three encoder blocks; the decoder mirrors them
PLANS = {
    "vgg16": (((4, 4), 1), ((7, 5), 2), ((5, 3), 2)),  # 30x40 -> 27x37 -> 11x17 -> 4x8
    "alexnet": (((4, 4), 1), ((5, 3), 2), ((5, 3), 2)),  # 28x38 -> 25x35 -> 11x17 -> 4x8
}
# Table 2's "c2": encoder output of 3x3 kernels at stride 1. Its dimensions (8448 = 12 x 22 x 32 for AlexNet,
# 8160 = 10 x 24 x 34 for VGG16) are those of three 3x3 stride-1 blocks; "c2_last" is the other reading
# (only the last block 3x3 stride 1, 10 x 9 x 15 for VGG16), which does not reproduce them.
VARIANTS = ("c1", "c2", "c2_last")


class CAEShapeError(ValueError):
    """A map grid too small for the CAE's kernels: the message says the smallest grid that works."""


def plan_for(grid: tuple[int, int], variant: str = "c1", plan: str = "auto") -> tuple:
    """Kernel/stride plan of the three encoder blocks for a map grid (h, w).

    `auto`: the AlexNet plan for grids smaller than VGG16's 30x40 (MatConvNet AlexNet 28x38, torchvision's
    29x39), the VGG16 plan otherwise (VGG16 and EfficientNet-Lite at 480x640 give 30x40)."""
    if variant not in VARIANTS:
        raise ValueError(f"CAE variant must be one of {VARIANTS}, got {variant!r}")
    if plan == "auto":
        plan = "alexnet" if grid[0] < 30 or grid[1] < 40 else "vgg16"
    if plan not in PLANS:
        raise ValueError(f"CAE plan must be auto or one of {sorted(PLANS)}, got {plan!r}")
    blocks = list(PLANS[plan])
    if variant == "c2":
        blocks = [((3, 3), 1)] * 3
    elif variant == "c2_last":
        blocks[-1] = ((3, 3), 1)
    return tuple(blocks)


def smallest_grid(blocks) -> tuple[int, int]:
    """The smallest (h, w) map for which every encoder block has at least one output position."""
    h = w = 1
    for (kh, kw), s in reversed(blocks):
        h, w = (h - 1) * s + kh, (w - 1) * s + kw
    return h, w


def encoder_grids(grid: tuple[int, int], blocks) -> list[tuple[int, int]]:
    """Grid after each encoder block (padding 0): [input, after enc1, after enc2, after enc3]."""
    sizes = [tuple(grid)]
    for (kh, kw), s in blocks:
        h, w = sizes[-1]
        sizes.append(((h - kh) // s + 1, (w - kw) // s + 1))
    return sizes


def _block(conv: nn.Module, channels: int) -> nn.Sequential:
    return nn.Sequential(conv, nn.BatchNorm2d(channels), nn.PReLU())  # PReLU: one shared slope


@dataclass(frozen=True)
class CAEConfig:
    """What defines a CAE: the input map shape, the channel widths and the encoder variant."""

    in_shape: tuple[int, int, int]  # (C, H, W) of the backbone map
    d1: int = 128
    d2: int = 128
    d3: int = 128
    variant: str = "c1"
    plan: str = "auto"


class CAE(nn.Module):
    """Layer norm, then the paper's three-block encoder and three-block decoder."""

    def __init__(self, cfg: CAEConfig):
        super().__init__()
        c, h, w = cfg.in_shape
        for name in ("d1", "d2", "d3"):
            if getattr(cfg, name) < 1:
                raise ValueError(f"CAE {name} must be at least 1, got {getattr(cfg, name)}")
        self.cfg = cfg
        blocks = plan_for((h, w), cfg.variant, cfg.plan)
        need = smallest_grid(blocks)
        if h < need[0] or w < need[1]:
            raise CAEShapeError(
                f"a {h}x{w} map is too small for the CAE ({cfg.variant}, kernels {[k for k, _ in blocks]}): it needs "
                f"at least {need[0]}x{need[1]}; raise features.height/width"
            )
        grids = encoder_grids((h, w), blocks)
        widths = [c, cfg.d1, cfg.d2, cfg.d3]
        self.norm = nn.LayerNorm([c, h, w], elementwise_affine=False, eps=1e-5)
        self.encoder = nn.Sequential(*[
            _block(nn.Conv2d(widths[i], widths[i + 1], k, stride=s, padding=0), widths[i + 1])
            for i, (k, s) in enumerate(blocks)
        ])
        dec = []
        for i in reversed(range(3)):
            (kh, kw), s = blocks[i]
            (h_in, w_in), (h_out, w_out) = grids[i + 1], grids[i]
            pad = (h_out - ((h_in - 1) * s + kh), w_out - ((w_in - 1) * s + kw))  # what floor() dropped
            dec.append(_block(
                nn.ConvTranspose2d(widths[i + 1], widths[i], (kh, kw), stride=s, padding=0, output_padding=pad),
                widths[i],
            ))
        self.decoder = nn.Sequential(*dec)
        self.code_shape = (cfg.d3, *grids[-1])

    @property
    def dim(self) -> int:
        """Descriptor dimension: d3 x the encoder's output grid."""
        return int(torch.tensor(self.code_shape).prod())

    def target(self, maps: torch.Tensor) -> torch.Tensor:
        """h(F): the layer-normalised map, what the decoder learns to reproduce."""
        return self.norm(maps.float())

    def encode(self, maps: torch.Tensor) -> torch.Tensor:
        return self.encoder(self.target(maps))

    def forward(self, maps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(reconstruction, target) for the training loss."""
        if self.decoder is None:
            raise ValueError("this CAE was loaded from encoder-only weights (a published model folder's last.fp16.pt): "
                             "it describes places but cannot reconstruct maps; train it (dvc repro) for its decoder")
        x = self.target(maps)
        return self.decoder(self.encoder(x)), x

    @torch.no_grad()
    def describe(self, maps: torch.Tensor) -> torch.Tensor:
        """Place descriptors: encoder output flattened in C, H, W order, L2-normalised."""
        return F.normalize(self.encode(maps).flatten(1), dim=1)
