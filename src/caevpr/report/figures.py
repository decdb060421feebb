"""Figures made from saved results, and writing figures and tables to `reports/`.

No backend is chosen here (a notebook keeps its inline figures); every figure function returns its
matplotlib Figure so the notebook shows it and `save_figure` writes it as PNG and PDF.
"""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

REGION_COLOURS = {"train": "tab:red", "val": "tab:blue", "test": "tab:green", "buffer": "0.75"}
LINE_STYLES = ("-", "--", ":", "-.")


def legend_below(fig: plt.Figure, handles, labels, ncol: int = 3, fontsize: int = 7):
    """One legend for the whole figure below its axes (whatever its length: figures are saved with
    bbox_inches="tight"), so that it never covers a curve."""
    fig.tight_layout()
    return fig.legend(handles, labels, loc="upper center", ncol=ncol, fontsize=fontsize, bbox_to_anchor=(0.5, 0.0),
                      frameon=False)


def route_map(split, title: str = "") -> plt.Figure:
    """The paper's Figure 4: every traversal's images coloured by region (train red, val blue, test green).

    Traversals with positions are drawn as maps; frame-indexed ones (Nordland, UACampus) as a strip over
    their frame numbers."""
    names = list(split.traversals)
    cols = min(3, len(names)) if len(names) > 1 else 1
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    placed = [t.positions for t in split.traversals.values() if t.positions is not None]
    origin = np.concatenate(placed).min(axis=0) if placed else None
    for ax, name in zip(axes.ravel(), names):
        t, labels = split.traversals[name], split.regions[name]
        on_map = t.positions is not None
        xy = t.positions - origin if on_map else np.column_stack([t.frames, np.zeros(len(t))])
        for region, colour in REGION_COLOURS.items():
            m = labels == region
            if m.any():
                ax.scatter(xy[m, 0], xy[m, 1], s=3 if on_map else 30, c=colour, label=f"{region} ({m.sum()})",
                           linewidths=0 if on_map else 1.0, marker="o" if on_map else "|")  # "|" is all line
        ax.set_title(f"{name} ({t.condition})", fontsize=9)
        if on_map:
            ax.set_aspect("equal")
            ax.set_xlabel("easting (m)")
            ax.set_ylabel("northing (m)")
        else:
            ax.set_xlabel("frame")
            ax.set_yticks([])
        ax.legend(fontsize=7, markerscale=3 if on_map else 1, loc="best")
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    fig.suptitle(title or "Route split: training (red), validation (blue), test (green)")
    fig.tight_layout()
    return fig


def image_grid(images: dict[str, list[np.ndarray]], titles: dict[str, list[str]] | None = None) -> plt.Figure:
    """Rows of images, one row per key (e.g. one traversal per row)."""
    rows, cols = len(images), max(len(v) for v in images.values())
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.5 * rows), squeeze=False)
    for r, (name, ims) in enumerate(images.items()):
        for c in range(cols):
            ax = axes[r, c]
            ax.axis("off")
            if c < len(ims):
                ax.imshow(ims[c])
                ax.set_title(titles[name][c] if titles else name, fontsize=8)
    fig.tight_layout()
    return fig


def training_curves(history: pd.DataFrame, title: str, raw_r1: float | None = None) -> plt.Figure:
    """Loss (training, validation reconstruction) and validation Recall@1/5 against epoch; epoch 0 is the
    untrained CAE, the dashed line the raw backbone map's Recall@1 on the same validation pairs."""
    fig, (ax_loss, ax_rec) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax_loss.plot(history["epoch"], history["train_loss"], label="training loss", marker=".")
    ax_loss.plot(history["epoch"], history["val_loss"], label="validation reconstruction loss", marker=".")
    ax_loss.set_xlabel("epoch")
    ax_loss.set_ylabel("MSE to the layer-normalised map")
    ax_loss.set_yscale("log")
    rec = history.dropna(subset=["val_r1"])
    ax_rec.plot(rec["epoch"], rec["val_r1"], marker="o", label="CAE Recall@1")
    ax_rec.plot(rec["epoch"], rec["val_r5"], marker="o", label="CAE Recall@5")
    if raw_r1 is not None:
        ax_rec.axhline(raw_r1, ls="--", c="0.4", label="raw backbone map Recall@1")
    ax_rec.set_xlabel("epoch (0 = untrained)")
    ax_rec.set_ylabel("validation recall")
    ax_rec.set_ylim(0, 1)
    fig.suptitle(title, fontsize=10)
    for ax in (ax_loss, ax_rec):  # each legend under its own axes
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
    fig.tight_layout()
    return fig
