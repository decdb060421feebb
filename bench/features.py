"""Feature-extraction speed: images/s per backbone, fp32 against the fast path (channels_last + bf16 autocast)
and the compiled fp32 path (features.compile: torch.compile with freezing, one image at a time; its
compilation time is shown apart, as `compile s`).

The paths of one backbone run in the same process on the same images (real photos shipped by
scikit-image, resized to the input resolution), after a warm-up batch, best of 3 rounds taken in turns;
each backbone gets its own process so that its peak RSS is its own. Speed does not depend on the weights,
so backbones without offline ImageNet weights run with random ones. `--layers` also splits one batch's time by layer type.
Beside each speed: the FLOPs per image (torch.utils.flop_counter), the GFLOP/s they make, and their share of
this machine's convolution limit in the path's precision, measured first in the same run (bench/limits.py).
Usage: python bench/features.py [--images 16] [--batch 8] [--repeat 3] [--layers]
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

BACKBONES = ["vgg16", "alexnet", "alexnet_matconvnet", "efficientnet_lite0"]
# (label, precision, compile): the eager fp32 baseline, the fast path (bf16 autocast where the CPU has bf16,
# else fp32), and features.compile (the fp32 path through torch.compile, one image at a time)
PATHS = (("fp32", "fp32", False), ("fast", "fast", False), ("compiled", "fp32", True))


def photos(n: int, height: int, width: int):
    import cv2
    import numpy as np
    import torch
    from skimage import data

    pics = [data.chelsea(), data.astronaut(), data.coffee(), data.rocket(), data.hubble_deep_field(), data.immunohistochemistry()]
    out = [cv2.resize(pics[i % len(pics)], (width, height), interpolation=cv2.INTER_AREA) for i in range(n)]
    return torch.from_numpy(np.stack(out)).permute(0, 3, 1, 2).contiguous()


def measure(name: str, n: int, batch: int, height: int, width: int, layers: bool = False, repeat: int = 1) -> dict:
    """images/s of both paths for one backbone (run in a child process): the best of `repeat` rounds, the
    two paths taking turns, so that a slow spell of a shared machine does not favour either."""
    import torch

    from caevpr.models import backbones
    from caevpr.store import extract

    weights = backbones.IMAGENET if name.startswith("efficientnet") else backbones.RANDOM
    bb = backbones.load_backbone(name, weights)
    x = photos(n, height, width)
    cpu = torch.device("cpu")
    row = {"backbone": name, "weights": bb.weights.split(":")[0]}
    warm_up: dict[str, float] = {}
    for _ in range(repeat):
        for label, prec, compile in PATHS:
            prec = extract.precision(True, cpu) if prec == "fast" else prec
            bb.trunk.to(memory_format=torch.channels_last if prec == "bf16-autocast" else torch.contiguous_format)
            if label not in warm_up:  # once per path; for the compiled one this is its compilation
                started = time.perf_counter()
                extract.compute_maps(bb, x[:batch], cpu, prec, compile)
                warm_up[label] = time.perf_counter() - started
            started = time.perf_counter()
            for i in range(0, n, batch):
                extract.compute_maps(bb, x[i:i + batch], cpu, prec, compile)
            row[f"{label} img/s"] = max(row.get(f"{label} img/s", 0.0), n / (time.perf_counter() - started))
            row[f"{label} precision"] = prec
    for label, _, _ in PATHS:
        row[f"{label} ratio"] = row[f"{label} img/s"] / row["fp32 img/s"]
    row["compile s"] = warm_up["compiled"]
    row.pop("fp32 ratio")
    from limits import flops

    row["GFLOP/img"] = flops(lambda: extract.compute_maps(bb, x[:1], cpu, "fp32")) / 1e9
    row["peak RSS GB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    if layers:
        row["layers"] = layer_times(bb, x[:batch], cpu)
    return row


def layer_times(bb, x, cpu) -> list[dict]:
    """ms per image of one batch by layer type, timed by hooks on the trunk's steps during `compute_maps`
    (fp32, then the fast path); what is left of the call is the input and output handling around the trunk."""
    import torch

    from caevpr.store import extract

    spent: dict[tuple[str, str], float] = {}
    started: dict[int, float] = {}
    path = {"label": ""}

    def before(module, _):
        started[id(module)] = time.perf_counter()

    def after(module, _, __):
        key = (type(module).__name__, path["label"])
        spent[key] = spent.get(key, 0.0) + time.perf_counter() - started[id(module)]

    hooks = [h for step in bb.trunk._steps for h in (step.register_forward_pre_hook(before), step.register_forward_hook(after))]
    for label, prec in (("fp32", "fp32"), ("fast", extract.precision(True, cpu))):
        bb.trunk.to(memory_format=torch.channels_last if prec == "bf16-autocast" else torch.contiguous_format)
        extract.compute_maps(bb, x, cpu, prec)  # warm-up
        path["label"] = label
        t0 = time.perf_counter()
        extract.compute_maps(bb, x, cpu, prec)
        total = time.perf_counter() - t0
        spent[("input/output around the trunk", label)] = total - sum(v for (k, lab), v in spent.items() if lab == label)
        path["label"] = ""
    for h in hooks:
        h.remove()
    kinds = dict.fromkeys(k for k, lab in spent if lab == "fp32")
    return [{"layer": k, "fp32 ms/img": 1000 * spent[(k, "fp32")] / len(x), "fast ms/img": 1000 * spent[(k, "fast")] / len(x),
             "ratio": spent[(k, "fp32")] / max(spent[(k, "fast")], 1e-9)} for k in kinds]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=16)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--backbones", nargs="+", default=BACKBONES)
    ap.add_argument("--repeat", type=int, default=3, help="rounds per path; the best is kept")
    ap.add_argument("--layers", action="store_true", help="also time one batch layer type by layer type")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(measure(args.child, args.images, args.batch, args.height, args.width, args.layers, args.repeat)))
        return 0

    import pandas as pd

    from limits import limits, machine, share

    lim = limits()
    rows = []
    for name in args.backbones:
        cmd = [sys.executable, __file__, "--child", name, "--images", str(args.images), "--batch", str(args.batch),
               "--height", str(args.height), "--width", str(args.width), "--repeat", str(args.repeat)] \
            + (["--layers"] if args.layers else [])
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
        print(f"{name}: done", file=sys.stderr)
    per_layer = [dict(backbone=r["backbone"], **layer) for r in rows for layer in r.pop("layers", [])]
    for r in rows:  # each path's share of this machine's convolution limit in its precision, measured above
        for label, _, _ in PATHS:
            limit = lim["conv bf16" if r[f"{label} precision"] == "bf16-autocast" else "conv fp32"]
            r[f"{label} GFLOP/s"] = r[f"{label} img/s"] * r["GFLOP/img"]
            r[f"{label} share of conv limit"] = share(r[f"{label} GFLOP/s"], limit)
    table = pd.DataFrame(rows).round(2)
    print(f"# feature extraction at {args.height}x{args.width}, {args.images} images, batch {args.batch}, best of {args.repeat} rounds")
    print(f"# {machine()}; this machine's limits now (bench/limits.py): " + ", ".join(f"{k} {v:.0f}" for k, v in lim.items()) + " GFLOP/s")
    print(table.to_markdown(index=False))
    if per_layer:
        print(f"\n# one batch of {args.batch}, time by layer type (summed over the trunk's layers of that type)")
        print(pd.DataFrame(per_layer).round(2).to_markdown(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
