"""The observations by camera: the order a stable sort by camera gives, and each one's flat
pixel, on the CPU's counting pass and on the chunked sort that other devices use."""

import pytest
import torch

from drprep_torch import camera_order


def _observations(m: int, cameras: int, widths: list[int], seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    # Camera 2 sees nothing: an empty run between full ones.
    camera = torch.randint(0, cameras, (m,), generator=g, dtype=torch.int32)
    camera[camera == 2] = 1
    width = torch.tensor(widths, dtype=torch.int64)
    x = torch.rand(m, generator=g) * (width[camera.long()] - 1e-3)
    y = torch.rand(m, generator=g) * 37
    return camera, torch.stack([x, y], 1).float(), width


def _expected(camera, pixel_xy, width):
    order = torch.sort(camera, stable=True).indices
    xy = pixel_xy[order].floor().long()
    return order, (xy[:, 1] * width[camera[order].long()] + xy[:, 0]).int()


def test_the_counting_pass_gives_a_stable_sorts_order_and_the_flat_pixels():
    camera, xy, width = _observations(50_021, 5, [64, 17, 33, 120, 9])
    order, pixel, starts = camera_order.by_camera(camera, xy, width, 5)
    want_order, want_pixel = _expected(camera, xy, width)
    assert torch.equal(order, want_order)
    assert torch.equal(pixel, want_pixel)
    assert starts == [0, *torch.cumsum(torch.bincount(camera.long(), minlength=5), 0).tolist()]
    assert starts[2] == starts[3]  # the empty camera's run


def test_the_chunked_sort_gives_the_same_order_and_pixels_across_chunk_edges(monkeypatch):
    monkeypatch.setattr(camera_order, "_ORDER_CHUNK", 4099)  # many chunks, odd edges
    camera, xy, width = _observations(50_021, 5, [64, 17, 33, 120, 9], seed=1)
    starts = [0, *torch.cumsum(torch.bincount(camera.long(), minlength=5), 0).tolist()]
    order, pixel = camera_order.by_camera_torch(camera, xy, width, starts)
    want_order, want_pixel = _expected(camera, xy, width)
    assert torch.equal(order, want_order)
    assert torch.equal(pixel, want_pixel)


def test_a_camera_index_past_the_cameras_is_refused_before_anything_is_written():
    camera, xy, width = _observations(1000, 5, [64, 17, 33, 120, 9])
    camera[17] = 5
    with pytest.raises(ValueError, match="obs_camera holds camera 5; there are 5"):
        camera_order.by_camera(camera, xy, width, 5)
