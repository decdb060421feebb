"""The split stage's image check against the reader: what the check passes, the features stage can read.

Every format the readers accept is written, then cut short the way a broken download is, and the check
must refuse every file `read_image` cannot decode; a JPEG or PNG cut short is refused by its missing end
marker too, whatever the decoder build makes of it."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from caevpr.datasets import registry
from caevpr.config import params
from caevpr.datasets.images import IMAGE_SUFFIXES, UnreadableImageError, check_readable, read_image
from conftest import smooth_rgb


def _write(path: Path, seed: int = 0) -> bytes:
    rgb = smooth_rgb(np.random.default_rng(seed), 240, 320)
    assert cv2.imwrite(str(path), rgb[:, :, 0] if path.suffix == ".pgm" else rgb[:, :, ::-1]), path
    return path.read_bytes()


@pytest.mark.parametrize("suffix", IMAGE_SUFFIXES)
def test_the_check_refuses_every_cut_short_file_the_reader_cannot_decode(tmp_path, suffix):
    whole = _write(tmp_path / f"whole{suffix}")
    assert check_readable(tmp_path / f"whole{suffix}") is None
    assert read_image(tmp_path / f"whole{suffix}").shape == (240, 320, 3)
    for keep in (3000, len(whole) // 2, len(whole) - 10, 0):
        cut = tmp_path / f"cut{keep}{suffix}"
        cut.write_bytes(whole[:keep])
        reason = check_readable(cut)
        try:
            read_image(cut)
        except UnreadableImageError:
            assert reason is not None, f"{cut.name}: the reader fails, the check passed it"
        if suffix in (".png", ".jpg", ".jpeg"):
            assert reason is not None and ("cut short" in reason or "cannot decode" in reason), (cut.name, reason)


def test_a_jpeg_cut_short_is_named_as_such_and_zero_padding_is_not(tmp_path):
    """The case PIL's verify() let through (it reads the header only): a JPEG cut at half."""
    whole = _write(tmp_path / "a.jpg")
    half = tmp_path / "half.jpg"
    half.write_bytes(whole[: len(whole) // 2])
    assert "end-of-image marker" in check_readable(half)
    padded = tmp_path / "padded.jpg"
    padded.write_bytes(whole + b"\x00" * 100)  # zero padding after the end marker is an intact JPEG
    assert check_readable(padded) is None


def test_a_truncated_jpeg_in_a_dataset_is_skipped_and_counted_or_named(tmp_path):
    """The authors' layout and Nordland copies are JPEGs: one cut to its first 3000 bytes stops the split
    stage naming it, or with data.skip_unreadable: true is skipped and counted, and every kept image reads."""
    for season, seed in (("summer", 1), ("winter", 2)):
        (tmp_path / season).mkdir()
        for n in (10, 20, 30, 40):
            _write(tmp_path / season / f"images-{n:05d}.jpg", seed + n)
    victim = tmp_path / "winter" / "images-00030.jpg"
    victim.write_bytes(victim.read_bytes()[:3000])
    data = dict(kind="nordland", root=str(tmp_path), traversals=[{"name": "summer", "condition": "summer"},
                                                                  {"name": "winter", "condition": "winter"}])
    with pytest.raises(UnreadableImageError, match="images-00030.jpg: unreadable image"):
        registry.open_dataset(params.DataParams(**data))
    ds = registry.open_dataset(params.DataParams(**data, skip_unreadable=True))
    assert list(ds.skipped) == [str(victim)] and [len(t) for t in ds.traversals] == [4, 3]
    for t in ds.traversals:
        for path in t.images:
            assert read_image(path).shape == (240, 320, 3)
