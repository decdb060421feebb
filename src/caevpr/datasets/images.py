"""Reading dataset images as RGB uint8 arrays, whatever they are stored as.

RobotCar stores raw Bayer mosaics (GBRG) that must be demosaiced; grayscale images are expanded to
three channels. `check_readable` is the integrity pass the split stage runs over every image: a full decode by
the same decoder, so that what passes it is what the features stage can read.
"""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from .traversal import DatasetError, Degradation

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


def degraded(rgb: np.ndarray, degrade: Degradation) -> np.ndarray:
    """`rgb` as the degradation says: OpenCV's luma (ITU-R BT.601) in all three channels when grayscale, then
    shrunk to width x height by pixel-area averaging (INTER_AREA, OpenCV's method for downscaling)."""
    if degrade.grayscale:
        rgb = np.repeat(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)[:, :, None], 3, axis=2)
    return cv2.resize(rgb, (degrade.width, degrade.height), interpolation=cv2.INTER_AREA)


def read_image(path: str | Path, image_format: str = "rgb", degrade: Degradation | None = None) -> np.ndarray:
    """Decode one image to an (H, W, 3) uint8 RGB array, degraded if `degrade` is given (`degraded`); raise
    UnreadableImageError naming the file."""
    rgb = _read_rgb(path, image_format)
    return rgb if degrade is None else degraded(rgb, degrade)


def _read_rgb(path: str | Path, image_format: str) -> np.ndarray:
    img = _decode(path, _read_bytes(path))
    if img.dtype != np.uint8:
        img = (img / (np.iinfo(img.dtype).max / 255.0)).astype(np.uint8)
    if img.ndim == 2:
        if image_format in _DEMOSAIC:
            return cv2.cvtColor(img, _DEMOSAIC[image_format])
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 4:
        img = img[:, :, :3]
    return np.ascontiguousarray(img[:, :, ::-1])  # OpenCV decodes to BGR


def _read_bytes(path: str | Path) -> np.ndarray:
    if not Path(path).is_file():
        raise UnreadableImageError(f"{path}: image file not found")
    return np.fromfile(str(path), dtype=np.uint8)


def _decode(path, data: np.ndarray) -> np.ndarray:
    """The one decoder of every reader (OpenCV), so the split stage's check and the features stage agree."""
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise UnreadableImageError(f"{path}: cannot decode image (truncated, corrupt or not an image)")
    return img


_PNG_SIGNATURE, _PNG_END = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"
_JPEG_START, _JPEG_END = b"\xff\xd8", b"\xff\xd9"


def cut_short(data: np.ndarray) -> str | None:
    """Why a JPEG or PNG file's bytes end before its image does (no end-of-image marker, no IEND chunk), else
    None. The pinned OpenCV refuses such files itself; this keeps the check strict with decoder builds that
    fill a JPEG's missing rows with grey and only warn. Looks at the first and last bytes alone (zero
    padding after a JPEG's end marker is allowed)."""
    head, tail = data[:8].tobytes(), data[-256:].tobytes().rstrip(b"\x00")
    if head[:2] == _JPEG_START and not tail.endswith(_JPEG_END):
        return "JPEG data end before the end-of-image marker (file cut short)"
    if head == _PNG_SIGNATURE and not tail.endswith(_PNG_END):
        return "PNG data end before the IEND chunk (file cut short)"
    return None


def check_readable(path: str | Path) -> str | None:
    """None when `read_image` can decode the file whole, else the reason it cannot.

    It decodes the file with the readers' own decoder (not PIL's header-only `verify`, which passes a JPEG
    cut short), and refuses a JPEG or PNG whose data end early whatever the decoder build makes of it.
    Cost: one full decode per image (bench/check.py measures it); registry.open_dataset runs it on every core."""
    try:
        data = _read_bytes(path)
        reason = cut_short(data)
        if reason:
            return reason
        _decode(path, data)
    except UnreadableImageError as err:
        return str(err).removeprefix(f"{path}: ")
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
