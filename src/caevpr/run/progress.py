"""Progress for long work, where the user watches it: tqdm bars, and in a stage notebook also the terminal.

On a terminal (a plain `caevpr ...` command) the bar goes to stderr as usual. In a notebook kernel (a stage run
by papermill under `dvc repro`, or JupyterLab) stderr is drawn as a red box, so the bar goes to stdout, and a
rendered notebook keeps only its last state as plain text (caevpr.run.notebook merges each output's
carriage-return updates). The same progress is mirrored to the terminal that started the stage, outside the
notebook: a live bar when that is a TTY, one line per update in a log (`dvc repro > log`, CI); `note()` sends
one line there, such as a finished training epoch.
"""
from __future__ import annotations

import io
import os
import sys
import time

from tqdm import tqdm

LOG_EVERY_S = 30.0  # a log gets a line at most this often per bar (and every step of a bar of at most SMALL)
SMALL = 50
LOG_FORMAT = "{desc}: {n_fmt}/{total_fmt} {unit} [{elapsed}<{remaining}, {rate_fmt}]"


def in_kernel() -> bool:
    return "ipykernel" in sys.modules


_terminal = None


def terminal():
    """The stream of the terminal (or log) that started this process, or None outside a notebook kernel.

    In a kernel, file descriptor 2 is captured into the notebook; `sys.stderr.fileno()` is ipykernel's copy of
    the original descriptor, so writing there reaches the terminal and not the notebook."""
    global _terminal
    if not in_kernel():
        return None
    if _terminal is None:
        try:
            _terminal = open(sys.stderr.fileno(), "w", buffering=1, encoding="utf-8", closefd=False)
        except (io.UnsupportedOperation, AttributeError, OSError, ValueError):
            _terminal = sys.__stderr__  # fd 2 not captured: it is the terminal
    return _terminal


def _is_tty(stream) -> bool:
    try:
        return os.isatty(stream.fileno())
    except (io.UnsupportedOperation, AttributeError, OSError, ValueError):
        return False


def note(line: str) -> None:
    """One line for the user watching the run: on the terminal when in a notebook kernel (not in the notebook),
    else on stderr (above any live bar)."""
    stream = terminal()
    if stream is None:
        tqdm.write(line, file=sys.stderr)
    else:
        stream.write(line + "\n")
        stream.flush()


class Bar(tqdm):
    """A tqdm bar that, in a notebook kernel, also shows on the terminal: a live bar on a TTY, else a line at
    most every LOG_EVERY_S seconds (every step for bars of at most SMALL steps) and one at the end. Bars with
    leave=False (the steps inside a training epoch) are mirrored only as a live bar."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._mirror = self._live = None
        self._logged_at, self._logged_n = 0.0, None
        stream = terminal()
        if stream is None or self.disable:
            return
        if _is_tty(stream):
            self._live = tqdm(total=self.total, initial=self.n, desc=self.desc, unit=self.unit, file=stream,
                              leave=self.leave, unit_scale=self.unit_scale)
        elif self.leave:
            self._mirror = stream
            self._log(force=True)

    def _log(self, force: bool = False) -> None:
        now = time.monotonic()
        small = self.total is not None and self.total <= SMALL
        if self.n == self._logged_n or not (force or small or now - self._logged_at >= LOG_EVERY_S):
            return
        self._logged_at, self._logged_n = now, self.n
        self._mirror.write(self.format_meter(**{**self.format_dict, "bar_format": LOG_FORMAT}) + "\n")
        self._mirror.flush()

    def update(self, n=1):
        out = super().update(n)
        if self._live is not None:
            self._live.n = self.n
            self._live.refresh()
        elif self._mirror is not None:
            self._log()
        return out

    def close(self):
        if self._live is not None:
            self._live.n = self.n
            self._live.close()
            self._live = None
        elif self._mirror is not None and not self.disable:
            self._log(force=True)
            self._mirror = None
        super().close()


def progress(iterable=None, **kwargs) -> tqdm:
    """`tqdm(iterable, **kwargs)`, on stdout in a notebook kernel and mirrored to the terminal (see the module)."""
    if in_kernel():
        kwargs.setdefault("file", sys.stdout)
        return Bar(iterable, **kwargs)
    return tqdm(iterable, **kwargs)
