"""This machine's own compute limit, measured now, and a path's share of it.

The machines this project runs on differ (an AMD EPYC with AVX512-BF16 and no AMX, Intel Xeons with AMX or
with neither), so a speed means little without the limit of the same CPU in the same run: the best fp32 and
bf16 throughput (GFLOP/s) of a compute-bound convolution shaped like VGG16's conv5 (512 -> 512, 3x3, on
30x40, batch 8) and of a 4096^3 matmul. FLOPs are counted with `torch.utils.flop_counter` (a multiply-add is
2 FLOPs), never typed in. The bf16 limits are measured only where bf16 is native (AMX or AVX512-BF16): elsewhere
the fast paths run fp32, and torch's bf16 fallback measures nothing they use (on an AVX2-only AMD EPYC one
4096^3 bf16 matmul did not finish in 5 minutes in a one-off trial). The other bench scripts import `limits()`, `flops()` and `machine()`.
Usage: python bench/limits.py [--repeat 5]
"""
from __future__ import annotations

import argparse
import copy
import sys
import time
from typing import Callable

import torch

from caevpr.run import machine as caevpr_machine
from caevpr.run.machine import bf16_supported  # the test the fast paths make


def machine() -> str:
    """CPU model, the bf16 hardware torch finds (AMX / AVX512-BF16 / neither, the probes the fast paths use),
    its vector ISA, the threads torch uses and torch's version (caevpr.run.machine, as stage provenance has it)."""
    return f"{caevpr_machine.label(caevpr_machine.describe())}, torch {torch.__version__}"


def flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call of `fn`, counted by torch.utils.flop_counter (convolutions, matmuls and their gradients)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def best_seconds(fn: Callable[[], object], repeat: int) -> float:
    """The fastest of `repeat` timed calls after one warm-up call."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def gflops(fn: Callable[[], object], repeat: int = 5) -> float:
    return flops(fn) / best_seconds(fn, repeat) / 1e9


def limits(repeat: int = 5) -> dict[str, float]:
    """GFLOP/s of the conv5-like convolution and the 4096^3 matmul, in fp32 and, where bf16 is native, bf16
    (channels_last bf16 tensors for the convolution, as the fast path runs it; fp32 the better of the two
    layouts, since the compiled fp32 path runs channels_last)."""
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(512, 512, 3, padding=1).eval().requires_grad_(False)
    x = torch.randn(8, 512, 30, 40)
    a, b = torch.randn(4096, 4096), torch.randn(4096, 4096)
    conv_cl, x_cl = copy.deepcopy(conv).to(memory_format=torch.channels_last), x.contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        fp32 = {"conv fp32": max(gflops(lambda: conv(x), repeat), gflops(lambda: conv_cl(x_cl), repeat)),
                "matmul fp32": gflops(lambda: a @ b, repeat)}
        if not bf16_supported():
            return fp32
        conv_bf16 = copy.deepcopy(conv).to(torch.bfloat16, memory_format=torch.channels_last)
        x_bf16 = x.to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
        a16, b16 = a.to(torch.bfloat16), b.to(torch.bfloat16)
        return {**fp32, "conv bf16": gflops(lambda: conv_bf16(x_bf16), repeat), "matmul bf16": gflops(lambda: a16 @ b16, repeat)}


def share(path_gflops: float, limit: float) -> str:
    return f"{100 * path_gflops / limit:.0f}%"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"# {machine()}")
    measured = limits(args.repeat)
    for name, value in measured.items():
        print(f"{name}: {value:.0f} GFLOP/s")
    if "conv bf16" not in measured:
        print("bf16: not measured (no native bf16 here, so the fast paths run fp32)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
