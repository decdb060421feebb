"""GPU figures: VGG16 conv5 extraction images/s at 480x640 in fp32 and AMP (bf16 autocast, channels_last),
and CAE training samples/s at batch 128 (VGG16 grid, d1 = d2 = d3 = 128) in fp32 and AMP, in one process.
Random weights (speed does not depend on them). Usage: python bench/gpu.py (run by bench/gpu.sh)."""
from __future__ import annotations

import sys
import time
from functools import partial
from pathlib import Path

import pandas as pd
import torch

from caevpr.models.backbones import load_backbone
from caevpr.models.cae import CAE, CAEConfig

sys.path.insert(0, str(Path(__file__).parent))
from train import train_step  # noqa: E402 (bench/train.py: the same step as the CPU benchmark)


def timed(fn, repeat: int) -> float:
    fn()
    torch.cuda.synchronize()
    started = time.perf_counter()
    for _ in range(repeat):
        fn()
    torch.cuda.synchronize()
    return (time.perf_counter() - started) / repeat


def main() -> int:
    if not torch.cuda.is_available():
        print("no CUDA device visible", file=sys.stderr)
        return 1
    dev = torch.device("cuda")
    rows = []
    vgg = load_backbone("vgg16", "random")
    vgg.trunk.to(dev)
    x = torch.rand(32, 3, 480, 640, device=dev) * 255
    for label, amp in (("fp32", False), ("AMP (bf16, channels_last)", True)):
        vgg.trunk.to(memory_format=torch.channels_last if amp else torch.contiguous_format)
        xx = x.contiguous(memory_format=torch.channels_last) if amp else x
        with torch.inference_mode():
            s = timed(lambda: vgg(xx, torch.bfloat16 if amp else None), 5)
        rows.append({"what": "VGG16 conv5 extraction, 480x640", "path": label, "per second": len(x) / s})
    maps = torch.randn(128, 512, 30, 40, device=dev)
    for label, amp in (("fp32", False), ("AMP (bf16)", True)):
        model = CAE(CAEConfig((512, 30, 40), 128, 128, 128)).to(dev)
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)

        step = partial(train_step, model, opt, maps, amp)
        rows.append({"what": "CAE training, batch 128 (VGG16 grid)", "path": label, "per second": len(maps) / timed(step, 10)})
    table = pd.DataFrame(rows)
    print(f"# {torch.cuda.get_device_name(0)}, torch {torch.__version__}, CUDA {torch.version.cuda}")
    print(table.round(1).to_markdown(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
