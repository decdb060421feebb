"""Progress bars for long work: tqdm's text bar, written to stdout when running inside a notebook kernel.

On a terminal the bar goes to stderr as usual. In a notebook (a stage run by papermill, or JupyterLab) stderr
is drawn as a red box, so the bar goes to stdout instead, and a rendered notebook keeps only its last state as
plain text (caevpr.notebook merges each output's carriage-return updates).
"""
from __future__ import annotations

import sys

from tqdm import tqdm


def progress(iterable=None, **kwargs) -> tqdm:
    """`tqdm(iterable, **kwargs)`, on stdout in a notebook kernel (see the module's docstring)."""
    if "ipykernel" in sys.modules:
        kwargs.setdefault("file", sys.stdout)
    return tqdm(iterable, **kwargs)
