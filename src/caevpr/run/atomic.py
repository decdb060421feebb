"""Writing outputs so that nothing half-written ever looks complete: temporary name, then rename. A write
that fails for lack of space stops with one line naming the folder, the space needed and free (DiskFull)."""
from __future__ import annotations

import errno
import hashlib
import os
import shutil
from contextlib import contextmanager
from pathlib import Path


class DiskFull(OSError):
    """A write that failed for lack of disk space. Its message is one line: the folder, how much the write
    needed and how much was free, and that a rerun resumes (every writer here keeps what was complete)."""

    def __init__(self, message: str):
        super().__init__(errno.ENOSPC, message)

    def __str__(self) -> str:
        return self.strerror


def is_disk_full(err: OSError) -> bool:
    """ENOSPC or a quota, or numpy's short write (`51200 requested and 23520 written`, no errno)."""
    return err.errno in (errno.ENOSPC, errno.EDQUOT) or (err.errno is None and " requested and " in str(err))


def free_bytes(folder: str | Path) -> int:
    """Free bytes on the filesystem of `folder` (or of its nearest existing parent)."""
    here = Path(folder).absolute()
    while not here.exists() and here != here.parent:
        here = here.parent
    return shutil.disk_usage(here).free


def size(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"


@contextmanager
def space_for(folder: str | Path, needed: int | None = None, what: str = "the write", written=None):
    """Turn a failed write inside the block into DiskFull when the disk is full. `needed`: bytes the block
    writes, if known; else `written()` (bytes written when it failed) gives a lower bound."""
    try:
        yield
    except DiskFull:
        raise
    except OSError as err:
        if not is_disk_full(err):
            raise
        if needed is not None:
            need = size(needed)
        else:
            done = written() if written else None
            need = f"more than the {size(done)} it had written" if done else "more space"
        raise DiskFull(f"{folder}: disk full: {what} needed {need}, {size(free_bytes(folder))} free there. Free some "
                       "space and rerun: it resumes where it stopped, nothing half-written is kept.") from err


def _size_of(path: Path) -> int:
    try:
        return path.stat().st_size if path.is_file() else sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    except OSError:
        return 0


@contextmanager
def atomic_write(path: str | Path, needed: int | None = None):
    """Yield a temporary path beside `path`; rename it onto `path` only if the block succeeds. A full disk
    stops with DiskFull naming `path`'s folder (`needed`: the bytes the file will take, if known)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with space_for(path.parent, needed, f"writing {path.name}", written=lambda: _size_of(tmp)):
            yield tmp
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def atomic_dir(path: str | Path):
    """Yield a fresh temporary folder beside `path`; it replaces `path` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in path.parent.glob(f".{path.name}.tmp-*"):  # left by a run that was killed
        shutil.rmtree(stale, ignore_errors=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.mkdir()
    try:
        with space_for(path.parent, None, f"writing {path.name}/", written=lambda: _size_of(tmp)):
            yield tmp
        old = path.with_name(f".{path.name}.tmp-{os.getpid()}-old")
        if path.exists():
            os.replace(path, old)  # two renames: the old folder is never deleted before the new one is in place
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def file_digest(path: str | Path, algorithm: str = "sha256") -> str:
    """Hex digest of a file's bytes, read in blocks (weights files are hundreds of MB): identities and checks."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, algorithm).hexdigest()
