"""DRPoints: one file, lossless, tied to its scene; moves between devices."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import safetensors
import safetensors.torch
import torch

from drprep_torch import DRPoints, InputError
from drprep_torch.points_file import FORMAT_VERSION, checksum


def _assert_same(a: DRPoints, b: DRPoints) -> None:
    for field in dataclasses.fields(DRPoints):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, torch.Tensor):
            assert x.dtype == y.dtype and torch.equal(x, y), field.name
        elif field.name == "views":
            for u, v in zip(x, y, strict=True):
                for key, t in u.state().items():
                    assert torch.equal(t, getattr(v, key)), key
        elif field.name == "info":  # how the run went is not saved: same inputs, same bytes
            assert x.to_json(run=False) == y.to_json(run=False)
        else:
            assert x == y, field.name


def test_fields_have_the_spec_shapes_and_dtypes(cornell_points):
    p = cornell_points
    n, m, lights = p.num_points, p.num_observations, len(p.light_names)
    expected = {
        "position": ((n, 3), torch.float32),
        "normal": ((n, 3), torch.float32),
        "object_id": ((n,), torch.int32),
        "primitive_id": ((n,), torch.int32),
        "light_visibility": ((n, lights), torch.float32),
        "irradiance": ((n, lights, 3), torch.float32),
        "obs_offsets": ((n + 1,), torch.int64),
        "obs_camera": ((m,), torch.int32),
        "obs_pixel": ((m, 2), torch.float32),
        "obs_radiance": ((m, 3), torch.float32),
        "obs_noisy": ((m,), torch.bool),
        "obs_highlight": ((m,), torch.uint8),
        "obs_mixed": ((m,), torch.bool),
        "obs_denoised": ((m, 3), torch.float32),
        "score": ((n,), torch.float32),
        "selected": ((n,), torch.bool),
    }
    for name, (shape, dtype) in expected.items():
        tensor = getattr(p, name)
        assert tuple(tensor.shape) == shape and tensor.dtype == dtype, name
    norms = torch.linalg.norm(p.normal, dim=1)
    torch.testing.assert_close(norms, torch.ones_like(norms), atol=1e-5, rtol=0)
    assert "62" in repr(p)[:20] or "points" in repr(p)


def test_save_load_roundtrip_is_lossless(cornell_scene, cornell_points, tmp_path):
    path = cornell_points.save(tmp_path / "points.safetensors")
    loaded = DRPoints.load(path, scene_hash=cornell_scene.content_hash)
    _assert_same(cornell_points, loaded)


def test_load_refuses_a_file_from_another_scene(cornell_points, tmp_path):
    path = cornell_points.save(tmp_path / "points.safetensors")
    with pytest.raises(InputError, match="made from another scene") as info:
        DRPoints.load(path, scene_hash="0" * 64)
    assert str(path) in str(info.value) and "scene_hash" in str(info.value)


_META = ("scene_hash", "geometry_hash", "object_names", "camera_names", "light_names", "info")


def _load_payload(path):
    """A points file as one dict: the metadata, ``tensors``, ``views``, ``checksum``,
    ``version``."""
    import json

    with safetensors.safe_open(str(path), framework="pt") as f:
        header = f.metadata()
        flat = {key: f.get_tensor(key) for key in f.keys()}
    views = [{} for _ in range(int(header["views"]))]
    tensors = {}
    for key, t in flat.items():
        if key.startswith("views."):
            _, c, name = key.split(".")
            views[int(c)][name] = t
        else:
            tensors[key] = t
    meta = json.loads(header["meta"])
    return {**meta, "tensors": tensors, "views": views, "checksum": header["checksum"],
            "version": header["version"]}  # fmt: skip


def _save_payload(path, payload):
    import json

    flat = {k: t.contiguous() for k, t in payload["tensors"].items()}
    for c, view in enumerate(payload["views"]):
        flat.update({f"views.{c}.{name}": t for name, t in view.items()})
    header = {
        "format": "drprep_torch.DRPoints",
        "version": str(payload["version"]),
        "views": str(len(payload["views"])),
        "meta": json.dumps({k: payload[k] for k in _META}, default=str),
        "checksum": payload["checksum"],
    }
    safetensors.torch.save_file(flat, str(path), metadata=header)


def test_load_refuses_an_older_format(cornell_points, tmp_path):
    path = cornell_points.save(tmp_path / "points.safetensors")
    payload = _load_payload(path)
    payload["version"] = FORMAT_VERSION - 1
    _save_payload(path, payload)
    with pytest.raises(InputError, match=f"format version {FORMAT_VERSION - 1}"):
        DRPoints.load(path)


@pytest.mark.parametrize("content", [b"not a points file", "pickle", "other tensors"])
def test_load_refuses_what_is_not_a_points_file(tmp_path, content):
    path = tmp_path / "points.safetensors"
    if content == "pickle":
        torch.save({"hello": torch.zeros(1)}, path)
    elif content == "other tensors":
        safetensors.torch.save_file({"hello": torch.zeros(1)}, str(path))
    else:
        path.write_bytes(content)
    with pytest.raises(InputError, match=r"not a (readable )?DRPoints file"):
        DRPoints.load(path)


def _resealed(change):
    """Edit a saved payload, then recompute its checksum: a file a faulty writer made."""

    def edit(payload):
        change(payload)
        meta = {k: payload[k] for k in _META}
        payload["checksum"] = checksum(payload["tensors"], payload["views"], meta)

    return edit


def _tensor(name, value):
    return _resealed(lambda p: p["tensors"].__setitem__(name, value(p["tensors"][name])))


def _add_one(t):
    t = t.clone()
    t.view(torch.uint8)[0] ^= 1
    return t


DAMAGED = {
    "a tensor missing": (
        _resealed(lambda p: p["tensors"].pop("obs_pixel")),
        "tensors",
        "missing obs_pixel",
    ),
    "an extra tensor": (
        _resealed(lambda p: p["tensors"].__setitem__("colour", torch.zeros(1))),
        "tensors",
        "unexpected ['colour']",
    ),
    "a view buffer missing": (
        _resealed(lambda p: p["views"][1].pop("normal")),
        "views[1]",
        "missing normal",
    ),
    "a view missing": (_resealed(lambda p: p["views"].pop()), "views", "one view per camera"),
    "a wrong dtype": (
        _tensor("obs_camera", lambda t: t.float()),
        "tensors.obs_camera",
        "torch.int32, got",
    ),
    "a wrong shape": (
        _tensor("position", lambda t: t[:, :2]),
        "tensors.position",
        "must be (",
    ),
    "observations that disagree in length": (
        _tensor("obs_radiance", lambda t: t[:-1]),
        "tensors.obs_radiance",
        "must be (",
    ),
    "offsets that do not end at the observations": (
        _tensor("obs_offsets", lambda t: torch.cat([t[:-1], t[-1:] + 5])),
        "tensors.obs_offsets",
        "must rise from 0",
    ),
    "offsets that fall": (
        _tensor("obs_offsets", lambda t: torch.cat([t[:1], t[2:3], t[1:2], t[3:]])),
        "tensors.obs_offsets",
        "must rise from 0",
    ),
    "a camera index past the cameras": (
        _tensor("obs_camera", lambda t: torch.where(torch.arange(len(t)) == 7, 3, t).int()),
        "tensors.obs_camera",
        "camera indices are 0..2",
    ),
    "an object index past the objects": (
        _tensor("object_id", lambda t: torch.where(torch.arange(len(t)) == 0, 7, t).int()),
        "tensors.object_id",
        "object indices are 0..6",
    ),
    "a highlight code that does not exist": (
        _tensor(
            "obs_highlight", lambda t: torch.where(torch.arange(len(t)) == 0, 9, t).to(t.dtype)
        ),
        "tensors.obs_highlight",
        "highlight codes",
    ),
    "a pixel outside its image": (
        _tensor("obs_pixel", lambda t: torch.where(torch.arange(len(t))[:, None] == 0, 1e6, t)),
        "tensors.obs_pixel",
        "outside their image",
    ),
    "a view pixel owned by no point": (
        _resealed(lambda p: p["views"][0]["point"].view(-1).__setitem__(0, 10**8)),
        "views[0].point",
        "point indices",
    ),
    "names that are not a list": (
        _resealed(lambda p: p.__setitem__("camera_names", "cam0")),
        "camera_names",
        "must be a list of names",
    ),
    "a changed value (checksum)": (
        lambda p: p["tensors"].__setitem__("obs_denoised", _add_one(p["tensors"]["obs_denoised"])),
        "checksum",
        "the file is damaged",
    ),
}


@pytest.mark.parametrize("case", list(DAMAGED))
def test_load_refuses_a_damaged_file_naming_the_field(cornell_points, tmp_path, case):
    change, field, message = DAMAGED[case]
    path = cornell_points.save(tmp_path / "points.safetensors")
    payload = _load_payload(path)
    change(payload)
    _save_payload(path, payload)
    with pytest.raises(InputError) as info:
        DRPoints.load(path)
    assert f"{path}: {field}" in str(info.value) if field else str(path) in str(info.value)
    assert message in str(info.value), str(info.value)


#: Camera tables a faulty writer could leave in a points file: what the Dataset builds rays from.
BAD_CAMERAS = {
    "a camera pose that is not finite": (
        _tensor("camera_to_world", lambda t: torch.where(torch.eye(4).bool()[None], math.nan, t)),
        "tensors.camera_to_world[0]",
        "contains NaN or Inf",
    ),
    "a camera pose that scales": (
        _tensor("camera_to_world", lambda t: t * torch.tensor([2.0, 2.0, 2.0, 1.0])[:, None]),
        "tensors.camera_to_world[0]",
        "is not a rigid transform",
    ),
    "a focal length of zero": (
        _tensor("intrinsics", lambda t: torch.where(torch.arange(4) == 0, 0.0, t)),
        "tensors.intrinsics[0].fx",
        "must be > 0",
    ),
    "an image of no pixels": (
        _tensor("image_sizes", lambda t: torch.where(torch.arange(2) == 1, 0, t)),
        "tensors.image_sizes",
        "below 1 pixel",
    ),
}


@pytest.mark.parametrize("case", list(BAD_CAMERAS))
def test_load_refuses_camera_tables_no_ray_can_be_built_from(cornell_points, tmp_path, case):
    change, field, message = BAD_CAMERAS[case]
    path = cornell_points.save(tmp_path / "points.safetensors", views=False)
    payload = _load_payload(path)
    change(payload)
    _save_payload(path, payload)
    with pytest.raises(InputError, match=message) as info:
        DRPoints.load(path)
    assert f"{path}: {field}" in str(info.value)


def test_load_refuses_a_file_with_a_flipped_byte_anywhere(cornell_points, tmp_path):
    path = cornell_points.save(tmp_path / "points.safetensors")
    raw = path.read_bytes()
    for position in range(97, len(raw), len(raw) // 23):
        damaged = bytearray(raw)
        damaged[position] ^= 0x10
        path.write_bytes(bytes(damaged))
        with pytest.raises(InputError, match=r"points\.safetensors"):
            DRPoints.load(path)


def test_save_is_atomic(cornell_points, tmp_path, monkeypatch):
    path = tmp_path / "points.safetensors"
    path.write_bytes(b"previous")

    def fail(target, tensors, metadata):
        Path(target).write_bytes(b"half a file")
        raise OSError("disk full")

    from drprep_torch import points_file

    monkeypatch.setattr(points_file, "_write_safetensors", fail)
    with pytest.raises(OSError):
        cornell_points.save(path)
    assert path.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["points.safetensors"]


def test_obs_point_and_count_follow_the_offsets(cornell_points):
    counts = cornell_points.obs_count
    assert int(counts.sum()) == cornell_points.num_observations
    obs_point = cornell_points.obs_point
    assert torch.equal(torch.bincount(obs_point, minlength=cornell_points.num_points), counts)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_to_cuda_moves_every_tensor(cornell_points):
    moved = cornell_points.to("cuda")
    assert moved.device.type == "cuda"
    assert all(v.point.is_cuda and v.radiance.is_cuda for v in moved.views)
    assert moved.obs_offsets.is_cuda and moved.camera_to_world.is_cuda
    _assert_same(cornell_points, moved.to("cpu"))


def test_a_file_without_views_keeps_its_cameras_and_names_what_it_lacks(cornell_points, tmp_path):
    path = cornell_points.save(tmp_path / "points.safetensors", views=False)
    loaded = DRPoints.load(path)
    assert loaded.views == [] and not loaded.has_views and cornell_points.has_views
    assert loaded.num_cameras == cornell_points.num_cameras == 3
    assert "3 cameras (no camera views)" in repr(loaded)
    for name in ("camera_to_world", "intrinsics", "image_sizes"):
        assert torch.equal(getattr(loaded, name), getattr(cornell_points, name))
    from drprep_torch.points import MissingViewsError
    from drprep_torch.stages.mixed_pixels import detect_mixed

    with pytest.raises(MissingViewsError, match="mixed-pixel detection reads each camera"):
        detect_mixed(loaded)


def test_info_reads_back_what_it_writes_and_names_a_bad_entry():
    from drprep_torch.errors import InputError
    from drprep_torch.points_info import PointsInfo, SurfaceRecord

    info = PointsInfo(
        rays={"primary": 10},
        surfaces={"floor": SurfaceRecord("textured", 61.5, 0.3)},
        seconds={"noise": 1.5},
    )
    assert PointsInfo.from_json(info.to_json()) == info
    assert "seconds" not in info.to_json(run=False)
    assert PointsInfo.from_json(info.to_json(run=False)).seconds == {}
    with pytest.raises(InputError, match=r"points.safetensors: info.'timing': is not an entry"):
        PointsInfo.from_json({"timing": {}}, "points.safetensors")
    bad_kind = {"surfaces": {"floor": {"kind": "shiny", "texture_z": 0.0, "view_z": 0.0}}}
    with pytest.raises(InputError, match=r"info\.surfaces\.floor\.kind: must be one of"):
        PointsInfo.from_json(bad_kind, "points.safetensors")


def test_each_cameras_observations_come_in_the_order_a_stable_sort_gives(cornell_points):
    points = cornell_points.replace(obs_camera=cornell_points.obs_camera.clone())
    order = torch.sort(points.obs_camera, stable=True).indices
    start = 0
    for c in range(points.num_cameras):
        index, pixel = points.pixels_of(c)
        assert torch.equal(index, order[start : start + len(index)])
        xy = points.obs_pixel[index].floor().long()
        width = int(points.image_sizes[c, 0])
        assert torch.equal(pixel, xy[:, 1] * width + xy[:, 0])
        start += len(index)
    assert start == points.num_observations
