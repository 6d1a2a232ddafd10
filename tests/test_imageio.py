"""EXR in and out, masks out, invalid pixels found."""

from __future__ import annotations

import subprocess
import sys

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


def test_a_write_the_system_refuses_is_an_os_error_and_keeps_the_previous_file(tmp_path):
    # A file-size limit (ulimit -f) makes the system refuse OpenEXR's writes as a full disk
    # would, without mounting one; the limit is set in a fresh process.
    path = tmp_path / "image.exr"
    path.write_bytes(b"the previous image")
    code = (
        "import errno, resource, sys\n"
        "import numpy as np\n"
        "from drprep_torch.imageio import write_exr\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 16, 1 << 16))\n"
        "noise = np.random.default_rng(0).random((256, 256, 3), dtype=np.float32)\n"
        "try:\n"
        "    write_exr(sys.argv[1], noise)\n"
        "except OSError as exc:\n"
        "    print(errno.errorcode[exc.errno], exc.strerror, sep=': ')\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "EFBIG: File too large", result.stdout
    assert path.read_bytes() == b"the previous image"
    assert [p.name for p in tmp_path.iterdir()] == ["image.exr"]
