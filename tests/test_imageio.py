"""EXR in and out, masks out, invalid pixels found."""

from __future__ import annotations

import numpy as np
import OpenEXR
import pytest

from drprep_torch import InputError
from drprep_torch.imageio import invalid_pixel_mask, read_exr, write_exr, write_mask_png


@pytest.mark.parametrize("half", [False, True])
def test_exr_roundtrip_keeps_unbounded_radiance(tmp_path, rng, half):
    rgb = (rng.random((7, 5, 3)) * 1e4).astype(np.float32)  # far above 1: nothing is clipped
    write_exr(tmp_path / "a.exr", rgb, half=half)
    back = read_exr(tmp_path / "a.exr")
    assert back.dtype == np.float32 and back.shape == (7, 5, 3)
    np.testing.assert_allclose(back, rgb, rtol=1e-3 if half else 0)


def test_reads_rgba_and_ignores_alpha(tmp_path, rng):
    rgba = rng.random((4, 6, 4)).astype(np.float32)
    channels = {c: np.ascontiguousarray(rgba[..., i]) for i, c in enumerate("RGBA")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, channels).write(str(tmp_path / "a.exr"))
    np.testing.assert_array_equal(read_exr(tmp_path / "a.exr"), rgba[..., :3])


def test_missing_and_corrupt_files_name_the_field(tmp_path):
    with pytest.raises(InputError, match=r"cams\.image: file not found"):
        read_exr(tmp_path / "none.exr", "cams.image")
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    with pytest.raises(InputError, match="not a readable OpenEXR file"):
        read_exr(tmp_path / "bad.exr")


def test_invalid_pixel_mask_counts_each_pixel_once():
    rgb = np.ones((2, 3, 3), np.float32)
    rgb[0, 0] = [np.nan, np.inf, -1]
    rgb[0, 1, 2] = np.inf
    rgb[1, 2, 0] = -0.5
    valid, counts = invalid_pixel_mask(rgb)
    assert (counts.nan, counts.inf, counts.negative, counts.total) == (1, 1, 1, 3)
    assert valid.sum() == 3


def test_mask_png_is_white_where_true(tmp_path):
    from PIL import Image

    mask = np.array([[True, False], [False, True]])
    write_mask_png(tmp_path / "m.png", mask)
    image = np.array(Image.open(tmp_path / "m.png"))
    np.testing.assert_array_equal(image, [[255, 0], [0, 255]])
