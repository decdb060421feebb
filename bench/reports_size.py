"""What the committed reports cost the git history: their size by kind, and what a regeneration adds to a
`git gc`'d pack.

Two figures: the gc'd pack of `reports/` alone in a fresh repository (what a regeneration that changes every
file adds at most, e.g. one on another CPU), and, with --from A --to B, how much the gc'd pack of this
repository grows from commit A to commit B (e.g. the commit before a regeneration and the regeneration).
Usage: python bench/reports_size.py [--from A --to B]
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def git(cwd, *args) -> str:
    return subprocess.run(["git", "-c", "user.name=bench", "-c", "user.email=bench@example.com", *args], cwd=cwd,
                          check=True, capture_output=True, text=True).stdout


def pack_bytes(repo: Path) -> int:
    """The repository's object store after `git gc` (packs and any loose objects), in bytes."""
    git(repo, "reflog", "expire", "--expire=now", "--all")
    git(repo, "gc", "-q", "--prune=now")  # objects no ref reaches are dropped, not kept loose
    objects = repo / "objects" if (repo / "objects").is_dir() else repo / ".git" / "objects"
    return sum(f.stat().st_size for f in objects.rglob("*") if f.is_file())


def history_bytes(clone: Path, commit: str) -> int:
    """The gc'd object store of a bare clone of this repository in which only `commit` (and its history) is
    reachable."""
    git(clone.parent, "clone", "-q", "--bare", "--no-local", str(ROOT), str(clone))
    sha = git(clone, "rev-parse", commit).strip()
    for ref in git(clone, "for-each-ref", "--format=%(refname)").split():
        git(clone, "update-ref", "-d", ref)
    git(clone, "update-ref", "refs/heads/bench", sha)
    git(clone, "symbolic-ref", "HEAD", "refs/heads/bench")
    return pack_bytes(clone)


def by_kind(reports: Path) -> Counter:
    sizes = Counter()
    for f in reports.rglob("*"):
        if f.is_file():
            sizes[f.suffix or f.name] += f.stat().st_size
    return sizes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="a")
    ap.add_argument("--to", dest="b")
    args = ap.parse_args()
    reports = ROOT / "reports"
    sizes = by_kind(reports)
    print(f"reports/ on disk: {sum(sizes.values()) / 1e6:.1f} MB in all")
    for kind, n in sizes.most_common():
        print(f"  {kind:>8}: {n / 1e6:6.2f} MB")
    with tempfile.TemporaryDirectory() as tmp:
        alone = Path(tmp) / "alone"
        shutil.copytree(reports, alone / "reports")
        git(alone, "init", "-q")
        git(alone, "add", "-A")
        git(alone, "commit", "-q", "-m", "reports")
        print(f"reports/ alone, gc'd pack: {pack_bytes(alone) / 1e6:.1f} MB "
              "(the most one regeneration can add: every file changed)")
        if args.a and args.b:
            before, after = (history_bytes(Path(tmp) / f"at{i}.git", commit) for i, commit in enumerate((args.a, args.b)))
            print(f"gc'd pack of the history up to {args.a}: {before / 1e6:.1f} MB; up to {args.b}: {after / 1e6:.1f} MB; "
                  f"added: {(after - before) / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
