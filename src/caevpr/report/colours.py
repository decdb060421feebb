"""Every figure's colours of the methods: one per method kind, its family's (methods.registry.colour; a CAE's c2
variants their own), members of a kind (PCA at several dimensions, CAEs of several sizes) in shades of it. Apart from
report/figures.py, so that the stages that draw only their own figures (training curves, the split) do not depend on
the method registry."""
from __future__ import annotations

import numpy as np

from ..methods import registry

UNKNOWN_COLOUR = "0.5"  # a saved result's kind that no registered family has


def family(kind: str, shape: str = "") -> str:
    """Which methods share a colour: its kind, and for a CAE whether it is a c2 variant (registry.shade_group)."""
    try:
        return registry.shade_group(kind, shape)
    except ValueError:
        return kind


def family_colour(kind: str, shape: str = "", shade: int = 0, shades: int = 1):
    """The family's colour; `shade` of `shades` members: from the full colour towards white (at most 55%)."""
    import matplotlib.colors as mcolors

    try:
        base = np.array(mcolors.to_rgb(registry.colour(kind, shape)))
    except ValueError:
        base = np.array(mcolors.to_rgb(UNKNOWN_COLOUR))
    t = 0.55 * shade / max(shades - 1, 1) if shades > 1 else 0.0
    return tuple(base + (1 - base) * t)
