"""What tracking a paper-sized dataset as a DVC dependency costs: `dvc status` on a synthetic tree.

The split and features stages list `${data.root}` as a dependency, so DVC hashes every file of the dataset
the first time it looks (`dvc status`, `dvc repro`) and keeps the hashes in its state database, keyed by
inode, size and modification time; later looks only stat the files. This makes a tree with the paper's file
count (five runs, 200,000 small files by default) inside a throwaway DVC project whose one stage depends
on it, and times:

- the first `dvc status` (hashes every file), the second (state database only), one after touching one
  file (rehashes that file alone);
- DVC's hashing speed on one large file (`dvc status` on a stage depending on a single file of --mb MB),
  against reading the same bytes with md5 in this process (the baseline, same run), for bytes/s at size.

    python bench/dvc_hash.py                  # 200,000 files, 1 KB each, and a 1024 MB file
    python bench/dvc_hash.py --files 20000    # quicker
"""
from __future__ import annotations

import argparse
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else the architecture."""
    try:
        return next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.machine()


def dvc(cwd: Path, *args: str) -> float:
    """Seconds one `dvc <args>` takes (it must succeed)."""
    started = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "dvc", *args], cwd=cwd, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"dvc {' '.join(args)} failed:\n{out.stdout}\n{out.stderr}")
    return time.perf_counter() - started


def project(where: Path, dep: str) -> Path:
    """A git + DVC project with one stage that depends on `dep` (an absolute path, as a dataset root is)."""
    where.mkdir()
    subprocess.run(["git", "init", "-q"], cwd=where, check=True)
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=where, check=True)
    (where / "dvc.yaml").write_text(f"stages:\n  split:\n    cmd: echo split\n    deps:\n      - {dep}\n")
    return where


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=200_000)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--kb", type=int, default=1, help="size of each small file")
    ap.add_argument("--mb", type=int, default=1024, help="size of the large file")
    ap.add_argument("--tmp", default=None, help="where to make the trees (default: the system's temp folder)")
    args = ap.parse_args()
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores; python {platform.python_version()}")
    base = Path(tempfile.mkdtemp(prefix="dvc_hash_", dir=args.tmp))
    try:
        rng = np.random.default_rng(0)
        tree = base / "robotcar"
        started = time.perf_counter()
        per_run = args.files // args.runs
        for r in range(args.runs):
            folder = tree / f"run{r}" / "stereo" / "centre"
            folder.mkdir(parents=True)
            for i in range(per_run):
                (folder / f"{1_418_000_000_000_000 + 62_500 * i}.png").write_bytes(rng.bytes(args.kb * 1024))
        n = per_run * args.runs
        print(f"tree: {n} files of {args.kb} KB in {args.runs} runs, written in {time.perf_counter() - started:.0f} s")
        p = project(base / "small", str(tree))
        first, second = dvc(p, "status"), dvc(p, "status")
        os.utime(next((tree / "run0" / "stereo" / "centre").iterdir()))
        touched = dvc(p, "status")
        big = base / "big.bin"
        with open(big, "wb") as f:
            for _ in range(args.mb):
                f.write(rng.bytes(2**20))
        started = time.perf_counter()
        h = hashlib.md5()
        with open(big, "rb") as f:
            while chunk := f.read(2**24):
                h.update(chunk)
        md5_s = time.perf_counter() - started
        q = project(base / "big", str(big))
        big_s = dvc(q, "status")
        empty = dvc(q, "status")  # a second look: what a dvc call costs with nothing to hash
        rows = [
            ("first dvc status (hashes every file)", first, f"{n / first:,.0f} files/s"),
            ("second dvc status (state database)", second, f"{second / first:.3f} of the first"),
            ("after touching one file", touched, f"{touched / first:.3f} of the first"),
            (f"first dvc status, one {args.mb} MB file", big_s, f"{args.mb / max(big_s - empty, 1e-9):,.0f} MB/s"),
            (f"md5 of the same {args.mb} MB in this process (baseline)", md5_s, f"{args.mb / md5_s:,.0f} MB/s"),
        ]
        w = max(len(r[0]) for r in rows)
        print(f"\n| {'case':<{w}} | seconds | rate |\n|{'-' * (w + 2)}|---:|---:|")
        for name, s, rate in rows:
            print(f"| {name:<{w}} | {s:.1f} | {rate} |")
        print(f"\nDVC's hashing runs at {(args.mb / max(big_s - empty, 1e-9)) / (args.mb / md5_s):.2f} of this process's md5 "
              f"speed on one large file; per small file it costs {1000 * (first - empty) / n:.2f} ms.")
    finally:
        shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
