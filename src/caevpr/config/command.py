"""Switch the pipeline to a ready configuration, after checking that its datasets and weights are there.

    caevpr config configs/paper.yaml      # check, then make it params.yaml; then: dvc repro
    caevpr config --check configs/paper.yaml
    caevpr config --restore               # put the committed default run back

Everything missing is listed at once, each with the path where it was looked for, before any work is
done; params.yaml is replaced (atomically) only when nothing is missing. `dvc repro` of another
configuration then overwrites the committed default run (params.yaml, dvc.lock, reports/); `--restore`
puts all of it back: the files from git's HEAD, reports/ files that run added removed, and data/ as HEAD's
dvc.lock records it: what no stage of HEAD's pipeline writes removed (DVC's cache keeps it), the outputs checked
out from DVC's local cache (what the cache lacks, `dvc repro` remakes).
For a long run beside the default, use `caevpr longrun` (its own worktree) instead.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

from ..datasets.registry import expected_paths
from ..datasets.traversal import DatasetError
from ..models.backbones import weights_problem
from ..run.atomic import atomic_write
from . import params as params_module

DEMO_ROOT = "data/demo"  # made by the demo stage, so never missing up front


def missing(P) -> list[str]:
    """What a run of params `P` needs and does not find: dataset folders and files, weights, checkpoints."""
    out = []
    for where, d in [("data", P.data)] + [(f"data.test_datasets[{i}]", d) for i, d in enumerate(P.data.test_datasets)]:
        if d.root == DEMO_ROOT:
            continue
        try:
            paths = expected_paths(d, where)
        except DatasetError as err:  # a layout no reader has
            out.append(str(err))
            continue
        if not Path(d.root).is_dir():
            out.append(f"{where} ({d.kind}): dataset root {d.root} not found")
            continue
        out += [f"{where} ({d.kind}): {p} not found" for p in paths[1:] if not p.exists()]
    for b in P.features.backbones:
        problem = weights_problem(b.name, b.weights)
        if problem:
            out.append(f"features.backbones: {problem}")
    if P.evaluate.netvlad and not Path(P.evaluate.netvlad).is_file():
        out.append(f"evaluate.netvlad: NetVLAD checkpoint {P.evaluate.netvlad} not found "
                   "(set it to null to report NetVLAD as not available)")
    return out


COMMITTED_RUN = ("params.yaml", "dvc.lock", "reports")  # what `dvc repro` of another configuration rewrites
OUTPUTS = Path("data")  # where the stages write what DVC caches (the datasets themselves live elsewhere)


def pipeline_outputs(root: Path) -> set[str]:
    """The output paths of every stage that dvc.yaml makes of root's params.yaml (DVC's own reading of it; a
    stage that dvc.lock still records but the params no longer make, such as an experiment's CAE, is not one)."""
    from dvc.repo import Repo

    with Repo(str(root)) as repo:
        return {Path(o.def_path).as_posix().rstrip("/") for o in repo.index.outs}


def strays(root: Path, outputs: set[str]) -> list[Path]:
    """What lies under root/data that none of `outputs` (paths relative to root) holds: another configuration's
    trained models, say. Left there, they change the hash of a stage that depends on a whole folder (evaluate
    on data/models)."""
    found = []
    for top, dirs, files in os.walk(root / OUTPUTS):
        rel = Path(top).relative_to(root).as_posix()
        keep = []
        for name in sorted(dirs) + sorted(files):
            path = f"{rel}/{name}"
            if path in outputs:
                continue  # an output: dvc checkout makes it what the lock says
            if name in dirs and any(o.startswith(path + "/") for o in outputs):
                keep.append(name)  # holds outputs further down: look inside
                continue
            found.append(root / path)
        dirs[:] = keep
    return found


def remove_strays(root: Path) -> list[Path]:
    """Remove what no stage of root's pipeline writes from root/data (see `strays`); returns it."""
    found = strays(root, pipeline_outputs(root))
    for path in found:
        shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
    return found


def restore(repo: str | Path = ".") -> bool:
    """Put the committed default run back in `repo`: COMMITTED_RUN as git's HEAD has it (reports/ files that
    HEAD lacks removed), then data/ as HEAD's dvc.lock records it: whatever no stage of HEAD's pipeline writes
    is removed (DVC's cache keeps it) and the outputs are checked out of DVC's local cache. Returns whether the
    cache held every output (when not, `dvc repro` remakes the rest)."""
    root = Path(repo)
    git = ["git", "-C", str(root)]
    subprocess.run([*git, "checkout", "HEAD", "--", *COMMITTED_RUN], check=True)
    subprocess.run([*git, "clean", "-fdq", "--", "reports"], check=True)  # untracked outputs of the other run; ignored files stay
    for path in remove_strays(root):
        print(f"removed {path.relative_to(root)} (not an output of the committed run; DVC's cache keeps it)")
    # --force: files another run added inside an output folder are removed too (DVC asks otherwise)
    out = subprocess.run([sys.executable, "-m", "dvc", "checkout", "--force", "--quiet"], cwd=root,
                         capture_output=True, text=True)
    if out.returncode:
        print(out.stderr.strip(), file=sys.stderr)
    return out.returncode == 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="caevpr config",
                                 description="Check a configuration's datasets and weights, then make it params.yaml.")
    ap.add_argument("config", nargs="?", help="a params file, e.g. configs/paper.yaml")
    ap.add_argument("--restore", action="store_true",
                    help="put the committed default run back (params.yaml, dvc.lock, reports/ from git; data/ from DVC's cache)")
    ap.add_argument("--check", action="store_true", help="only check; leave params.yaml as it is")
    ap.add_argument("--to", default=str(params_module.DEFAULT_PATH), help="the params file to write (default: params.yaml)")
    args = ap.parse_args(argv)
    if args.restore:
        complete = restore()
        print("restored the committed default run: params.yaml, dvc.lock and reports/ from git's HEAD, data/ from DVC's cache"
              + ("" if complete else "; some outputs were not in the cache: `dvc repro` remakes them"))
        return 0 if complete else 1
    if not args.config:
        ap.error("give a configuration file (e.g. configs/paper.yaml) or --restore")
    try:
        P = params_module.load(args.config)
    except params_module.ParamsError as err:
        print(err, file=sys.stderr)
        return 2
    problems = missing(P)
    if problems:
        print(f"{args.config}: {len(problems)} thing(s) missing; nothing was changed:", file=sys.stderr)
        for p in problems:
            print(f"  - {p}", file=sys.stderr)
        print("See docs/datasets.md for where each dataset comes from and how to lay it out.", file=sys.stderr)
        return 1
    if args.check:
        print(f"{args.config}: every dataset and weights file is in place")
        return 0
    with atomic_write(Path(args.to)) as tmp:
        shutil.copyfile(args.config, tmp)
    print(f"{args.config}: every dataset and weights file is in place; copied to {args.to}. Next: dvc repro "
          f"(it replaces the committed default run's dvc.lock and reports/; `caevpr config --restore` puts it back)")
    return 0
