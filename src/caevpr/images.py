"""Reading dataset images as RGB uint8 arrays, whatever they are stored as.

RobotCar stores raw Bayer mosaics (GBRG) that must be demosaiced; grayscale images are expanded to
three channels. `check_readable` is the cheap integrity pass the split stage runs over every image.
"""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from .data import DatasetError

# OpenCV names Bayer patterns by the second row's first two pixels, so a GBRG mosaic
# (row 0: G B G B ..., row 1: R G R G ...) needs its "GR" code; tests/test_robotcar.py checks it.
_DEMOSAIC = {"bayer_gbrg": cv2.COLOR_BayerGR2RGB}


class UnreadableImageError(DatasetError):
    """An image file that cannot be decoded (truncated, corrupt, or not an image)."""


def mosaic_gbrg(rgb: np.ndarray) -> np.ndarray:
    """Sample an RGB image through a GBRG colour filter array (what the RobotCar camera records)."""
    raw = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    raw[0::2, 0::2] = rgb[0::2, 0::2, 1]
    raw[0::2, 1::2] = rgb[0::2, 1::2, 2]
    raw[1::2, 0::2] = rgb[1::2, 0::2, 0]
    raw[1::2, 1::2] = rgb[1::2, 1::2, 1]
    return raw


def read_image(path: str | Path, image_format: str = "rgb") -> np.ndarray:
    """Decode one image to an (H, W, 3) uint8 RGB array; raise UnreadableImageError naming the file."""
    data = np.fromfile(str(path), dtype=np.uint8) if Path(path).is_file() else None
    if data is None:
        raise UnreadableImageError(f"{path}: image file not found")
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise UnreadableImageError(f"{path}: cannot decode image (truncated, corrupt or not an image)")
    if img.dtype != np.uint8:
        img = (img / (np.iinfo(img.dtype).max / 255.0)).astype(np.uint8)
    if img.ndim == 2:
        if image_format in _DEMOSAIC:
            return cv2.cvtColor(img, _DEMOSAIC[image_format])
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 4:
        img = img[:, :, :3]
    return np.ascontiguousarray(img[:, :, ::-1])  # OpenCV decodes to BGR


def check_readable(path: str | Path) -> str | None:
    """Return None when the file is an intact image, else the reason it is not (no full decode)."""
    try:
        with Image.open(path) as im:
            im.verify()
    except Exception as err:  # PIL raises many types for broken files
        return f"{type(err).__name__}: {err}"
    return None


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp")


def list_images(folder: str | Path, layout: str) -> list[Path]:
    """The image files of one dataset folder in natural order (`img2` before `img10`).

    Hidden files are ignored; any other non-image file is an error naming it, since a stray file in an
    image folder usually means the folder is not the one intended. `layout` describes it for messages."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: image folder not found (expected {layout})")
    files = [p for p in folder.iterdir() if not p.name.startswith(".")]
    strays = [p for p in files if p.is_dir() or p.suffix.lower() not in IMAGE_SUFFIXES]
    if strays:
        raise DatasetError(
            f"{strays[0]}: not an image file ({len(strays)} such entries in {folder}; expected {layout}); "
            f"move it out of the image folder"
        )
    if not files:
        raise DatasetError(f"{folder}: no images (expected {layout})")
    return sorted(files, key=natural_key)


def natural_key(path: Path) -> tuple:
    """Sort key that compares the digit runs of a file name as numbers."""
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name))
