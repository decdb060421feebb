"""The RobotCar SDK reader on fixtures written in that exact layout (real Bayer GBRG mosaics)."""
import numpy as np
import pytest

from caevpr.datasets import registry
from caevpr.config import params
from caevpr.datasets import robotcar
from caevpr.datasets.traversal import DatasetError
from caevpr.datasets.images import UnreadableImageError, read_image
from caevpr.datasets.robotcar import IMAGE_DIR, INS_FILE
from conftest import write_sdk_run


def test_positions_are_interpolated_at_image_timestamps(tmp_path):
    ts, _, _, _, _ = write_sdk_run(tmp_path, "run", n=6)
    trav = robotcar.read_run(tmp_path, "run", "sun")
    assert len(trav) == 6 and trav.image_format == "bayer_gbrg"
    np.testing.assert_array_equal(trav.timestamps, ts)
    expected_east = 620_000.0 + 4.0 * (ts - ts[0]) * 1e-6
    np.testing.assert_allclose(trav.positions[:, 0], expected_east, atol=1e-3)
    np.testing.assert_allclose(trav.distance_travelled()[-1], 4.0 * 5 * 0.25, atol=1e-3)


def test_bayer_gbrg_is_demosaiced_to_the_original_colours(tmp_path):
    _, rgb, _, _, _ = write_sdk_run(tmp_path, "run", n=3, seed=4)
    trav = robotcar.read_run(tmp_path, "run", "sun")
    for path, original in zip(trav.images, rgb):
        out = read_image(path, trav.image_format)
        assert out.shape == original.shape and out.dtype == np.uint8
        err = np.abs(out[2:-2, 2:-2].astype(float) - original[2:-2, 2:-2]).mean()
        swapped = np.abs(out[2:-2, 2:-2, ::-1].astype(float) - original[2:-2, 2:-2]).mean()
        assert err < 4.0, f"demosaic error {err:.2f} grey levels"
        assert swapped > 2 * err  # red and blue are where they belong


def test_images_outside_the_gps_span_name_the_run(tmp_path):
    write_sdk_run(tmp_path, "2014-12-09-13-21-02", n=4, gps_margin_us=-300_000)
    with pytest.raises(DatasetError, match=r"run '2014-12-09-13-21-02'.*outside the INS time span"):
        robotcar.read_run(tmp_path, "2014-12-09-13-21-02", "sun")


def test_missing_run_and_empty_traversal(tmp_path):
    with pytest.raises(DatasetError, match="run folder not found"):
        robotcar.read_run(tmp_path, "nope", "sun")
    (tmp_path / "empty" / IMAGE_DIR).mkdir(parents=True)
    with pytest.raises(DatasetError, match="has no images"):
        robotcar.read_run(tmp_path, "empty", "sun")


def test_duplicate_ins_timestamps_are_an_error(tmp_path):
    write_sdk_run(tmp_path, "run", n=3)
    ins = tmp_path / "run" / INS_FILE
    lines = ins.read_text().splitlines()
    ins.write_text("\n".join(lines + [lines[5]]) + "\n")
    with pytest.raises(DatasetError, match="duplicate INS timestamp"):
        robotcar.read_run(tmp_path, "run", "sun")


def _data_params(root, skip=False):
    return params.DataParams(
        root=str(root), skip_unreadable=skip,
        traversals=[params.TraversalParams(name="a", condition="day"), params.TraversalParams(name="b", condition="night")],
    )


def test_dataset_root_missing_names_path_and_parameter(tmp_path):
    with pytest.raises(DatasetError, match=r"does-not-exist.*data\.root"):
        registry.open_dataset(_data_params(tmp_path / "does-not-exist"))


def test_unreadable_image_is_named_or_skipped_and_counted(tmp_path):
    write_sdk_run(tmp_path, "a", n=4, seed=1)
    write_sdk_run(tmp_path, "b", n=4, seed=2)
    victim = sorted((tmp_path / "b" / IMAGE_DIR).iterdir())[1]
    victim.write_bytes(victim.read_bytes()[:200])  # truncated PNG
    with pytest.raises(UnreadableImageError, match=victim.name) as err:
        registry.open_dataset(_data_params(tmp_path))
    assert "skip_unreadable" in str(err.value)
    ds = registry.open_dataset(_data_params(tmp_path, skip=True))
    assert list(ds.skipped) == [str(victim)]
    assert [len(t) for t in ds.traversals] == [4, 3]
    with pytest.raises(UnreadableImageError, match=victim.name):
        read_image(victim, "bayer_gbrg")
