"""A run longer than a session (the full configs/real.yaml run: hours of CAE training on 2 cores) done in
pieces that survive a fresh checkout. What the run is (`runs/<name>/run.yaml`: a configuration and the keys
set over it) and its checkpoints (`runs/<name>/models/`) are committed; the run itself happens in a git
worktree `.runs/<name>` (git-ignored), where `dvc repro` recomputes the features and resumes the training.

    caevpr longrun start runs/real   # worktree at HEAD, params and checkpoints put in place
    cd .runs/real && . .venv/bin/activate && PYTHONPATH=$PWD/src nice dvc repro
    caevpr longrun save runs/real    # checkpoints further on than the saved ones, and new scores, back

A published run's checkpoints leave the tree (issue 45); `start` takes them back from git's history for any
CAE that pieces.csv names and the worktree lacks. Resuming is train.py's: a checkpoint is taken up only when
its identity (code version, configuration, seed, precision, the stores' weights and images) is this run's.
`runs/<name>/pieces.csv` says which epochs ran
on which machine and commit. The evaluation is carried the same way: each method's scores on each pair
(`data/scores/<pair>/*.npz`, store/scores.py) are saved to `runs/<name>/scores/<pair>/`, and taken up by the
evaluate stage of a later session when their identity is still the run's; each records its machine and commit.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from datetime import date
from pathlib import Path

import pandas as pd
import yaml

from . import machine
from .atomic import atomic_write
from .provenance import git_state

SAVED = ("state.pt", "best.pt")  # train.py rewrites last.pt from state.pt when it reloads a finished CAE
MODELS = Path("data/models")
SCORES = Path("data/scores")  # the evaluate stage's saved scores, one folder per pair


class LongRunError(ValueError):
    """A long run that cannot start or be saved; the message names the file and what to do."""


@dataclass
class Progress:
    """How far one CAE's training is, from its checkpoint."""

    config: str
    epoch: int
    history: list[dict]

    @classmethod
    def of(cls, folder: Path) -> "Progress | None":
        import torch

        state = folder / "state.pt"
        if not state.is_file():
            return None
        s = torch.load(state, map_location="cpu", weights_only=True)
        return cls(folder.name, int(s["epoch"]), list(s["history"]))

    def seconds(self, after: int) -> float:
        """Seconds of the epochs after epoch `after` (as train.py timed them)."""
        return float(sum(h["seconds"] for h in self.history if h["epoch"] > after))

    def last_r1(self) -> float | None:
        rows = [h for h in self.history if h["val_r1"] == h["val_r1"]]  # not NaN: epochs with validation recall
        return rows[-1]["val_r1"] if rows else None


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True, text=True).stdout.strip()


def params_of(run: Path, root: Path) -> str:
    """The run's params.yaml: its configuration with the `set` keys (dotted, as `dvc exp run -S`) replaced."""
    spec_file = run / "run.yaml"
    if not spec_file.is_file():
        raise LongRunError(f"{spec_file} not found: a long run is a folder with run.yaml (config: and set:)")
    spec = yaml.safe_load(spec_file.read_text()) or {}
    config = root / str(spec.get("config", ""))
    if not spec.get("config") or not config.is_file():
        raise LongRunError(f"{spec_file}: config {spec.get('config')!r} is not a file of the repository")
    P = yaml.safe_load(config.read_text())
    for key, value in (spec.get("set") or {}).items():
        *path, last = key.split(".")
        node = P
        for k in path:
            if not isinstance(node.get(k), dict):
                raise LongRunError(f"{spec_file}: set {key!r}: {config.name} has no section {k!r} there")
            node = node[k]
        if last not in node:
            raise LongRunError(f"{spec_file}: set {key!r}: {config.name} has no key {last!r} to replace")
        node[last] = value
    head = f"# made by `caevpr longrun start {run.relative_to(root)}` from {spec['config']}; do not edit here\n"
    return head + yaml.safe_dump(P, sort_keys=False)


def _copy(files: list[Path], to: Path) -> None:
    for f in files:
        with atomic_write(to / f.name, needed=f.stat().st_size) as tmp:
            shutil.copyfile(f, tmp)


def _run_reports(tree: Path) -> dict[str, bytes]:
    """The committed report files the run has rewritten in its worktree (path: content)."""
    changed = _git(tree, "diff", "--name-only", "-z", "HEAD", "--", "reports").split("\0")
    return {f: (tree / f).read_bytes() for f in changed if f and (tree / f).is_file()}


def _clear_reports(tree: Path, ours: dict[str, bytes]) -> None:
    """Remove the committed default run's reports from the worktree, all but those the run made itself (`ours`,
    put back as they were), so that reports/ holds only this run's outputs: `caevpr publish` refuses a file that
    no stage of the run writes (the default run's EfficientNet-Lite training figures, say)."""
    for f in _git(tree, "ls-files", "-z", "--", "reports").split("\0"):
        if f in ours:
            (tree / f).write_bytes(ours[f])
        elif f:
            (tree / f).unlink(missing_ok=True)


def start(run: str | Path, root: str | Path = ".") -> Path:
    """Make (or move to HEAD) the worktree `.runs/<name>`, clear it of the default run's committed reports,
    write its params.yaml and put in it each saved checkpoint that is further on than its own. Returns the
    worktree."""
    root, run = Path(root).resolve(), Path(run).resolve()
    params = params_of(run, root)
    tree = root / ".runs" / run.name
    head = _git(root, "rev-parse", "HEAD")
    ours = _run_reports(tree) if tree.exists() else {}  # taken before a forced checkout can overwrite them
    if not tree.exists():
        _git(root, "worktree", "prune")
        _git(root, "worktree", "add", "--detach", str(tree), head)
    elif _git(tree, "rev-parse", "HEAD") != head:
        lock = (tree / "dvc.lock").read_bytes() if (tree / "dvc.lock").is_file() else None
        _git(tree, "checkout", "--detach", "-f", head)  # the worktree's changes: params.yaml, dvc.lock, its reports
        if lock is not None:
            (tree / "dvc.lock").write_bytes(lock)  # so DVC sees what it ran there, and reruns only what changed
    _clear_reports(tree, ours)
    with atomic_write(tree / "params.yaml") as tmp:
        tmp.write_text(params)
    for name, target in ((".venv", root / ".venv"), ("../shared", root.parent / "shared")):
        link = tree / name
        if target.exists() and not link.exists():
            link.symlink_to(target)  # the params' ../shared/... paths resolve from the worktree as from the root
    for saved in sorted((run / "models").glob("*/")):
        here = tree / MODELS / saved.name
        mine, theirs = Progress.of(saved), Progress.of(here)
        if mine and (theirs is None or mine.epoch > theirs.epoch):
            _copy([saved / f for f in SAVED if (saved / f).is_file()], here)
            print(f"{saved.name}: checkpoint after epoch {mine.epoch} restored")
    for config in from_history(run, root):
        if Progress.of(tree / MODELS / config) is None:
            epoch = restore_from_history(run, root, config, tree / MODELS / config)
            print(f"{config}: checkpoint after epoch {epoch} restored from git's history (it has left the tree)")
    for pair, files in _new_scores(run / "scores", tree / SCORES, replace=False).items():
        _copy(files, tree / SCORES / pair)
        print(f"{pair}: {len(files)} saved method scores put in place")
    return tree


def _new_scores(source: Path, target: Path, replace: bool = True) -> dict[str, list[Path]]:
    """Per pair, the score files of `source` that `target` lacks or (`replace`) holds with other bytes."""
    out = {}
    for folder in sorted(p for p in source.glob("*") if p.is_dir()):
        there = lambda f: target / folder.name / f.name  # noqa: E731
        files = [f for f in sorted(folder.glob("*.npz"))
                 if not there(f).is_file() or (replace and there(f).read_bytes() != f.read_bytes())]
        if files:
            out[folder.name] = files
    return out


def from_history(run: Path, root: Path) -> list[str]:
    """The CAEs pieces.csv names whose checkpoints are no longer in the tree: a finished run's leave it once
    it is published (issue 45), and stay in git's history."""
    pieces = run / "pieces.csv"
    if not pieces.is_file():
        return []
    return [c for c in dict.fromkeys(read_pieces(pieces)["config"]) if not (run / "models" / c / "state.pt").is_file()]


def restore_from_history(run: Path, root: Path, config: str, to: Path) -> int:
    """Write `config`'s checkpoint files as the last commit that added or changed them had them into `to`;
    returns its epoch."""
    rel = (run / "models" / config).relative_to(root).as_posix()
    commit = _git(root, "log", "-1", "--diff-filter=AM", "--format=%H", "--", f"{rel}/state.pt")
    if not commit:
        raise LongRunError(f"{run / 'pieces.csv'} names {config}, but git's history holds no {rel}/state.pt: "
                           f"its training starts again from epoch 1 once the row is removed from pieces.csv")
    to.mkdir(parents=True, exist_ok=True)
    for f in SAVED:
        blob = subprocess.run(["git", "-C", str(root), "show", f"{commit}:{rel}/{f}"], capture_output=True)
        if blob.returncode == 0:
            with atomic_write(to / f, needed=len(blob.stdout)) as tmp:
                Path(tmp).write_bytes(blob.stdout)
    return Progress.of(to).epoch


def read_pieces(path: Path) -> pd.DataFrame:
    """pieces.csv with its commits and dates as text: a short hash of digits only (`1234567`, or `12e4567`, which
    reads as a number in scientific notation) would otherwise come back as a number and be rewritten as one."""
    return pd.read_csv(path, dtype={"commit": str, "date": str, "config": str, "machine": str})


def save(run: str | Path, root: str | Path = ".") -> pd.DataFrame:
    """Copy each of the worktree's checkpoints that is further on than the saved one (or than pieces.csv records:
    a published CAE's checkpoints leave the tree, its pieces stay) into `runs/<name>/models/` and add a row per CAE
    to pieces.csv (epochs, seconds, this machine, the worktree's commit), and each method's scores the worktree has
    and the run has not (or has with other bytes) into `runs/<name>/scores/<pair>/`. Returns the run's progress,
    one row per CAE."""
    root, run = Path(root).resolve(), Path(run).resolve()
    tree = root / ".runs" / run.name
    if not tree.is_dir():
        raise LongRunError(f"{tree} not found: run `caevpr longrun start {run.relative_to(root)}` first")
    pieces_file = run / "pieces.csv"
    pieces = read_pieces(pieces_file) if pieces_file.is_file() else pd.DataFrame()
    commit = git_state(tree)["commit"]
    recorded = pieces.groupby("config")["to_epoch"].max().to_dict() if len(pieces) else {}
    rows, progress = [], []
    for here in sorted((tree / MODELS).glob("*/")):
        now = Progress.of(here)
        if now is None:
            continue
        before = Progress.of(run / "models" / here.name)
        after = max(before.epoch if before else 0, recorded.get(here.name, 0))
        if now.epoch > after:
            _copy([here / f for f in SAVED if (here / f).is_file()], run / "models" / here.name)
            rows.append({"date": date.today().isoformat(), "config": now.config, "from_epoch": after + 1,
                         "to_epoch": now.epoch, "seconds": round(now.seconds(after), 1), "commit": commit,
                         "machine": machine.label(machine.describe())})
        progress.append({"config": now.config, "epoch": max(now.epoch, after), "val_r1": now.last_r1()})
    if rows:
        with atomic_write(pieces_file) as tmp:
            pd.concat([pieces, pd.DataFrame(rows)], ignore_index=True).to_csv(tmp, index=False)
    for pair, files in _new_scores(tree / SCORES, run / "scores").items():
        _copy(files, run / "scores" / pair)
        print(f"{pair}: {len(files)} method scores saved to {(run / 'scores' / pair).relative_to(root)}")
    return pd.DataFrame(progress)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="caevpr longrun", description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=["start", "save"])
    ap.add_argument("run", help="the run's folder, e.g. runs/real (holding run.yaml)")
    a = ap.parse_args(argv)
    try:
        if a.action == "start":
            tree = start(a.run)
            print(f"then: cd {os.path.relpath(tree)} && . .venv/bin/activate && PYTHONPATH=$PWD/src nice dvc repro")
        else:
            print(save(a.run).to_string(index=False))
    except LongRunError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
