"""Demo-town rendering speed: seconds per frame of this checkout's renderer against a baseline commit's, in one process.

Both renderers draw the same frames (every `--step`-th frame of each default traversal, one core, no PNG
encoding) in alternating rounds, so that a busy machine slows both alike; the frames must be byte-identical
(a speed-up that changes the town is not one). The baseline's renderer is read with `git show`: its
src/caevpr/datasets/town.py, or src/caevpr/demo.py at a commit before the subpackages.
Usage: python bench/demo.py [--baseline 34786fe] [--step 20] [--rounds 3]
"""
from __future__ import annotations

import argparse
import hashlib
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import yaml

from caevpr.datasets import town
from limits import machine

ROOT = Path(__file__).resolve().parents[1]


# where the flat package's modules that the old demo.py imported live now
FLAT_IMPORTS = {"from .progress import": "from ..run.progress import", "from .images import": "from .images import",
                "from .io import": "from ..run.atomic import", "from .robotcar import": "from .robotcar import"}


def baseline_module(rev: str):
    """The town renderer at `rev`, imported as a module of caevpr.datasets (its relative imports resolve; a
    demo.py from before the subpackages has them pointed at where those modules live now)."""
    def show(path):
        return subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, capture_output=True, text=True)

    found = show("src/caevpr/datasets/town.py")
    if found.returncode == 0:
        source = found.stdout
    else:
        source = show("src/caevpr/demo.py").stdout
        for old, new in FLAT_IMPORTS.items():
            source = source.replace(old, new)
    path = Path(tempfile.mkdtemp()) / "town_baseline.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("caevpr.datasets.town_baseline", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def frames(module, p: dict, step: int) -> tuple[float, str, int]:
    """(seconds, sha256 of every frame's bytes, frames) of one round with `module`'s renderer."""
    world = module.build_world(p["seed"], p["blocks"], p["block_m"], p["street_m"], p["route_m"])
    drives = [module.plan_drive(world, t["name"], t["condition"], module.drive_seed(p["seed"], i), p["frame_m"])
              for i, t in enumerate(p["traversals"])]
    renderer = module.Renderer(world, p["width"], p["height"])
    digest, n, seconds = hashlib.sha256(), 0, 0.0
    for d in drives:
        for k in range(0, len(d.timestamps), step):
            started = time.perf_counter()
            rgb = renderer.frame(d, k)
            seconds += time.perf_counter() - started
            digest.update(rgb.tobytes())
            n += 1
    return seconds, digest.hexdigest(), n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="34786fe", help="commit whose renderer is the baseline")
    ap.add_argument("--step", type=int, default=20, help="render every step-th frame of each traversal")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    p = yaml.safe_load((ROOT / "params.yaml").read_text())["demo"]
    modules = {f"baseline ({args.baseline})": baseline_module(args.baseline), "this checkout": town}
    totals, digests = {k: 0.0 for k in modules}, {}
    for _ in range(args.rounds):
        for label, module in modules.items():
            seconds, digest, n = frames(module, p, args.step)
            totals[label] += seconds
            digests[label] = digest
    if len(set(digests.values())) != 1:
        print("the renderers draw different frames:", digests, file=sys.stderr)
        return 1
    base = totals[next(iter(modules))]
    print(f"{machine()}; {n} frames of {p['width']}x{p['height']} per round, {args.rounds} rounds, frames identical")
    print(pd.DataFrame([{"renderer": k, "s/frame": v / (n * args.rounds), "time vs baseline": v / base}
                        for k, v in totals.items()]).to_markdown(index=False, floatfmt=".3f"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
