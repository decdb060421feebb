"""TODO"""
from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

from ..run.atomic import atomic_write

JPEG_QUALITY = 85


def save_figure(fig: plt.Figure, stem: str | Path, photo: bool = False) -> list[Path]:
    """Write `fig` as stem.png and stem.pdf (atomically), its title (what it shows, of which datasets) also
    as the files' Title metadata, so a figure file says what it is. A `photo` figure (a grid of camera
    images) is written as stem.jpg alone, its title in the JPEG comment: as PNG and PDF it took 5.6 MB, and
    every regeneration of the reports added that to the git history again."""
    out = []
    title = fig.get_suptitle()
    for ext in ("jpg",) if photo else ("png", "pdf"):
        path = Path(f"{stem}.{ext}")
        with atomic_write(path) as tmp:
            if ext == "jpg":
                kwargs = {"pil_kwargs": {"quality": JPEG_QUALITY, "optimize": True, "comment": title.encode()}}
            else:  # no creation date in the PDF, so the same figure gives the same bytes
                kwargs = {"metadata": ({"CreationDate": None} if ext == "pdf" else {}) | ({"Title": title} if title else {})}
            fig.savefig(tmp, format=ext, dpi=150, bbox_inches="tight", **kwargs)
        out.append(path)
    return out


def figure_title(path: str | Path) -> str:
    """The title `save_figure` stored in a PNG (Title) or JPEG (comment) file."""
    from PIL import Image

    with Image.open(path) as im:
        return im.text.get("Title", "") if im.format == "PNG" else im.info.get("comment", b"").decode()


def show_photo(fig: plt.Figure, dpi: int = 100):
    """A photo figure for a notebook's output, as a JPEG (a PNG of camera images is several MB in the
    rendered notebook and its HTML); the figure is closed so that it is not drawn a second time."""
    import io

    from IPython.display import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="jpg", dpi=dpi, bbox_inches="tight", pil_kwargs={"quality": JPEG_QUALITY, "optimize": True})
    plt.close(fig)
    return Image(data=buf.getvalue(), format="jpeg")


def save_table(df: pd.DataFrame, stem: str | Path, caption: str = "", markdown: pd.DataFrame | None = None) -> list[Path]:
    """Write `df` as stem.csv and stem.md (with the caption above the Markdown table); `markdown`, if
    given, is the same table formatted for reading (e.g. best values in bold)."""
    csv, md = Path(f"{stem}.csv"), Path(f"{stem}.md")
    with atomic_write(csv) as tmp:
        df.to_csv(tmp, index=False)
    with atomic_write(md) as tmp:
        shown = df if markdown is None else markdown
        Path(tmp).write_text((f"{caption}\n\n" if caption else "") + shown.to_markdown(index=False) + "\n")
    return [csv, md]
