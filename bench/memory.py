"""Peak memory (RSS) of the feature, training and evaluation stages as the data grows.

Each case runs in its own process (so its peak RSS is its own) on synthetic data of the real sizes:
stores of 1k, 4k and 16k EfficientNet-Lite0 maps (112x30x40 float16), filled by the real `extract.extract`
(with a cheap stand-in trunk of that output shape: memory does not depend on the weights), one training
epoch of a small CAE streamed from them, and the evaluation's nearest-neighbour search and distance
histograms with the store as database and 1000 queries; then the raw VGG16 map (614,400-d float16,
7,500 database x 1,000 queries); then the baselines stage's PCA of VGG16 maps (614,400-d) to 4096
components: fitted whole on --pca-maps random maps, and at the paper's scale (--paper-pca-maps, 24,000
training maps, too slow to fit whole on 2 cores: about 7e14 flops for the Gram matrix alone) each of its
steps at full size, with the Gram and component passes cut to their first 3 blocks of columns (memory
does not grow with the number of blocks, only time). Peak RSS is printed per case, with its ratio to the
smallest case. Needs ~22 GB of free disk under --dir (the paper-scale store is a sparse file of zeros).
Usage: python bench/memory.py [--dir /tmp/caevpr-bench] [--sizes 1000 4000 16000] [--only pca]
"""
from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

LITE0, VGG16 = (112, 30, 40), (512, 30, 40)


def _fake_backbone():
    import torch

    from caevpr.models.backbones import PREPROCESS, Backbone, Trunk

    class Pool(torch.nn.Module):  # stride-16 pooling and a 1x1 convolution: the 112x30x40 shape of lite0 at 480x640
        def __init__(self):
            super().__init__()
            self.conv = torch.nn.Conv2d(3, LITE0[0], 1)

        def forward(self, x):
            return self.conv(torch.nn.functional.avg_pool2d(x, 16))

    return Backbone("efficientnet_lite0", Trunk({"pool": Pool()}), PREPROCESS["inception"], "random:bench")


def _store_with(path: Path, n: int, shape, seed: int | None):
    """A complete store of n random maps written directly (for the evaluation cases); with seed None, a sparse
    file of zeros (nothing written: the paper-scale PCA case, whose memory does not depend on the values)."""
    import numpy as np

    from caevpr.store import features

    path.mkdir(parents=True, exist_ok=True)
    features.create_npy(path / features.MAPS, (n, *shape))
    if seed is not None:
        offset, rng = features.data_offset(path / features.MAPS), np.random.default_rng(seed)
        with (path / features.MAPS).open("r+b") as fh:
            for a in range(0, n, 256):
                block = rng.standard_normal((min(256, n - a), *shape), dtype=np.float32).astype(features.DTYPE)
                fh.seek(offset + a * block[0].nbytes)
                fh.write(block.tobytes())
    index = {"version": features.FORMAT_VERSION, "backbone": "bench", "weights": "random", "preprocess": "none", "height": 0,
             "width": 0, "precision": "fp32", "dtype": "float16", "shape": [n, *shape], "image_format": "rgb",
             "images": [f"{path.name}/{i}" for i in range(n)]}
    (path / features.INDEX).write_text(json.dumps(index))
    return features.open_store(path)


def case(kind: str, n: int, root: Path) -> dict:
    """Run one case in this process; return what it did and its peak RSS."""
    import numpy as np
    import torch

    from caevpr.store import features
    from caevpr.retrieval import search
    from caevpr.store import mapsets as T

    started = time.perf_counter()
    store_path = root / f"lite0-{n}"
    if kind == "features":
        import cv2

        from caevpr.store import extract

        image = root / "image.png"
        if not image.exists():
            cv2.imwrite(str(image), np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8))
        shutil.rmtree(store_path, ignore_errors=True)
        extract.extract(_fake_backbone(), [str(image)] * n, store_path, batch_size=16, workers=2, fast=False, desc=f"features {n}")
    elif kind == "train":
        from caevpr.models.cae import CAE, CAEConfig

        store = features.open_store(store_path)
        maps = T.MapSet.of([(store, np.arange(n))])
        model = CAE(CAEConfig(LITE0, 8, 8, 8))
        opt = torch.optim.Adam(model.parameters())
        for a in range(0, n, 128):  # one epoch at the paper's batch 128
            recon, target = model(maps.read(np.arange(a, min(a + 128, n))))
            loss = torch.nn.functional.mse_loss(recon, target)
            opt.zero_grad()
            loss.backward()
            opt.step()
    elif kind == "prepare":  # the evaluation cases' query and VGG16 stores, made in a process of their own
        _store_with(root / "lite0-queries", 1000, LITE0, 1)
        _store_with(root / "vgg16-db", n, VGG16, 2)
        _store_with(root / "vgg16-queries", 1000, VGG16, 3)
    elif kind in ("evaluate", "evaluate-vgg16"):
        if kind == "evaluate":
            db, q = features.open_store(store_path), features.open_store(root / "lite0-queries")
        else:
            db, q = features.open_store(root / "vgg16-db"), features.open_store(root / "vgg16-queries")
        dbd, qd = search.RawMaps(db, np.arange(len(db))), search.RawMaps(q, np.arange(len(q)))
        search.top_k(qd, dbd, 20, chunk=1024)
        search.distance_histograms(qd, dbd, [np.array([i % len(db)]) for i in range(len(q))], chunk=1024)
    elif kind == "pca":  # the whole fit, as the baselines stage runs it
        from caevpr.models import pca as BL

        store = _store_with(root / "vgg16-pca", n, VGG16, 4)
        started = time.perf_counter()
        BL.fit_pca(T.MapSet.of([(store, np.arange(n))]), 4096, out=root / "pca-4096.npz")
    elif kind == "pca-paper":  # each step of fit_pca at full size; the two passes over columns cut to 3 blocks
        from caevpr.models import gram as G
        from caevpr.models import pca as BL

        maps = T.MapSet.of([(_store_with(root / "vgg16-paper", n, VGG16, None), np.arange(n))])  # sparse: zeros
        columns, k = (lambda a, b: G.map_columns(maps, a, b)), min(4096, BL.pca_rank(n))
        blocks = G.column_blocks(n, int(np.prod(VGG16)), 2**29)
        gram = G.gram_matrix(columns, n, blocks[:3], torch.float32)  # the float32 Gram matrix of N > 8192 maps
        gram.normal_(generator=torch.Generator().manual_seed(0))  # in place: zeros have no spectrum; the solver's
        # results mean nothing here (the matrix is not symmetric), only its memory and time are measured
        norms = G.normalise_gram(gram).abs() + 1.0
        G.centre_gram(gram)
        w, u = BL._top_eigen(gram, k, exact_up_to=8192)  # the randomized solver, as fit_pca runs it here
        del gram
        coefficients = (u / w.abs().clamp(min=1e-6).sqrt()).float()
        del u
        for a, b in blocks[:3]:
            BL._component_block(columns, a, b, (1.0 / norms).float()[:, None], coefficients)
    return {"case": kind, "maps": n, "seconds": round(time.perf_counter() - started, 1),
            "peak RSS GB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default="/tmp/caevpr-bench")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 4000, 16000])
    ap.add_argument("--vgg16-database", type=int, default=7500)
    ap.add_argument("--pca-maps", type=int, default=4200)
    ap.add_argument("--paper-pca-maps", type=int, default=24000)
    ap.add_argument("--only", choices=["pca"], help="run only the PCA cases")
    ap.add_argument("--case", nargs=2, help=argparse.SUPPRESS)  # internal: run one case in this process
    args = ap.parse_args()
    root = Path(args.dir)
    root.mkdir(parents=True, exist_ok=True)
    if args.case:
        print(json.dumps(case(args.case[0], int(args.case[1]), root)))
        return 0
    import pandas as pd

    rows = []
    plan = [("prepare", args.vgg16_database)] + [(k, n) for n in args.sizes for k in ("features", "train", "evaluate")] \
        + [("evaluate-vgg16", args.vgg16_database)]
    pca = [("pca", args.pca_maps), ("pca-paper", args.paper_pca_maps)]
    plan = pca if args.only == "pca" else plan + pca
    for kind, n in plan:
        out = subprocess.run([sys.executable, __file__, "--dir", str(root), "--case", kind, str(n)],
                             capture_output=True, text=True)
        if out.returncode:
            print(out.stderr, file=sys.stderr)
            return out.returncode
        row = json.loads(out.stdout.strip().splitlines()[-1])
        print(row, file=sys.stderr, flush=True)
        if kind != "prepare":
            rows.append(row)
    table = pd.DataFrame(rows)
    smallest = table[table["maps"] == min(args.sizes)].set_index("case")["peak RSS GB"]
    table["ratio to 1k"] = [r["peak RSS GB"] / smallest.get(r["case"], float("nan")) for _, r in table.iterrows()]
    if args.only:
        table = table.drop(columns="ratio to 1k")
    print(f"# peak RSS per stage and data size (synthetic data of the real shapes), torch threads: {__import__('torch').get_num_threads()}")
    print(table.round(2).to_markdown(index=False))
    shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
