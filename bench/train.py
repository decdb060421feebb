"""CAE training speed: samples/s of one optimisation step at batch 128, fp32 against the fast paths (bf16 autocast,
and bf16 autocast with channels_last tensors: what training uses where the CPU has native bf16; elsewhere it trains in fp32).

Both run in this process on the same random maps of the VGG16 grid (512x30x40, d1 = d2 = d3 = 128: the
paper's OursV), after a warm-up step; speed does not depend on the values. Peak RSS is the process's.
Beside each speed: FLOPs per sample (forward and backward, torch.utils.flop_counter), the GFLOP/s they make and
their share of this machine's convolution limit in the path's precision, measured in the same run (bench/limits.py).
Usage: python bench/train.py [--batch 128] [--steps 2] [--shape 512 30 40]
"""
from __future__ import annotations

import argparse
import resource
import sys
import time

import pandas as pd
import torch
import torch.nn.functional as F

from caevpr.models.cae import CAE, CAEConfig
from caevpr.run.machine import bf16_supported
from limits import flops, limits, machine, share


def train_step(model: CAE, opt, x: torch.Tensor, fast: bool) -> None:
    """One reconstruction step on the batch `x`, under bf16 autocast when `fast` (also used by bench/gpu.py)."""
    with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=fast):
        recon, target = model(x)
        loss = F.mse_loss(recon.float(), target)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def step_time(model: CAE, opt, x: torch.Tensor, fast: bool) -> float:
    started = time.perf_counter()
    train_step(model, opt, x, fast)
    return time.perf_counter() - started


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--shape", type=int, nargs=3, default=[512, 30, 40])
    args = ap.parse_args()
    lim = limits()  # this machine's limit, in the same run
    torch.manual_seed(0)
    x = torch.randn(args.batch, *args.shape)
    rows = []
    for label, fast, cl in (("fp32", False, False), ("bf16 autocast", True, False),
                            ("bf16 autocast + channels_last (training's path where bf16 is native; else fp32)", True, True)):
        model = CAE(CAEConfig(tuple(args.shape), 128, 128, 128))
        xx = x.contiguous(memory_format=torch.channels_last) if cl else x
        if cl:
            model = model.to(memory_format=torch.channels_last)
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        step_time(model, opt, xx, fast)  # warm-up
        seconds = sum(step_time(model, opt, xx, fast) for _ in range(args.steps))
        step_flops = flops(lambda: train_step(model, opt, xx, fast))  # forward and backward
        speed = args.batch * args.steps / seconds
        gf = speed * step_flops / args.batch / 1e9
        rows.append({"path": label, "samples/s": speed, "GFLOP/sample": step_flops / args.batch / 1e9, "GFLOP/s": gf,
                     "share of conv limit": share(gf, lim["conv bf16" if fast and bf16_supported() else "conv fp32"]),
                     "peak RSS GB so far": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20})
    table = pd.DataFrame(rows)
    table["ratio"] = table["samples/s"] / table["samples/s"].iloc[0]
    print(f"# CAE training step, map {'x'.join(map(str, args.shape))}, batch {args.batch}, {args.steps} steps after a warm-up")
    print(f"# {machine()}; this machine's limits now (bench/limits.py): " + ", ".join(f"{k} {v:.0f}" for k, v in lim.items()) + " GFLOP/s")
    print(table.round(2).to_markdown(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
