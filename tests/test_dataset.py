"""DRPointDataset, its batch sampler and torch's loaders (workers, DistributedSampler)."""

from __future__ import annotations

import dataclasses
import os
import socket

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from drprep_torch import DRPoints
from drprep_torch.points_info import VIEW_DEPENDENT
from drprep_torch.training.dataset import DRPointDataset, SampleWeights
from drprep_torch.training.sample_table import observed_target_mask
from drprep_torch.training.sampling import DRPointBatchSampler, batch_loader


@pytest.fixture(scope="module")
def dataset(cornell_points):
    return DRPointDataset(cornell_points, fraction=0.1)


def _observations(loader) -> torch.Tensor:
    return torch.cat([batch["observation"] for batch in loader])


def test_samples_are_the_selected_observations_with_their_rays(cornell_scene, cornell_points):
    flags = cornell_points.replace(
        obs_noisy=torch.arange(cornell_points.num_observations) % 5 == 0,
        obs_mixed=torch.arange(cornell_points.num_observations) % 7 == 0,
    )
    ds = DRPointDataset(flags, fraction=0.3, weights=SampleWeights(mixed=0.0, noisy=0.25))
    selected = ds.selected_points[cornell_points.obs_point]
    assert len(ds) == int(selected.sum()) > 0
    batch = ds[torch.arange(len(ds))]
    obs = batch["observation"]
    assert torch.equal(obs, torch.nonzero(selected).squeeze(1))
    point = cornell_points.obs_point[obs]
    assert torch.equal(batch["point"], point)
    assert torch.equal(batch["object"], cornell_points.object_id[point].long())
    assert torch.equal(batch["camera"], cornell_points.obs_camera[obs].long())
    assert torch.equal(batch["pixel"], cornell_points.obs_pixel[obs])
    observed = observed_target_mask(cornell_points, "view_dependent")[obs, None]
    target = torch.where(
        observed, cornell_points.obs_radiance[obs], cornell_points.obs_denoised[obs]
    )
    assert torch.equal(batch["radiance"], target)
    expected_weight = torch.ones(len(obs))
    expected_weight[flags.obs_noisy[obs]] = 0.25
    expected_weight[flags.obs_mixed[obs]] = 0.0
    assert torch.equal(batch["weight"], expected_weight)
    for c, camera in enumerate(cornell_scene.cameras):
        mine = batch["camera"] == c
        origins, directions = camera.rays(batch["pixel"][mine].double().numpy())
        np.testing.assert_allclose(batch["direction"][mine].numpy(), directions, atol=1e-6)
        np.testing.assert_allclose(batch["origin"][mine].numpy(), origins, atol=1e-6)
    # Each ray reaches its point: the point lies on the ray, in front of the camera.
    to_point = cornell_points.position[point] - batch["origin"]
    along = (to_point * batch["direction"]).sum(1)
    off_ray = (to_point - along[:, None] * batch["direction"]).norm(dim=1)
    assert (along > 0).all()
    assert float(off_ray.max()) < 1e-4 * float(along.max())


def test_an_observed_targets_footprint_is_its_pixels_square_a_denoised_ones_the_point(
    cornell_scene, cornell_points
):
    """``direction + dx * footprint[0] + dy * footprint[1]`` points along the camera's ray
    through ``pixel + (dx, dy)`` where the target is the pixel's observed value; a denoised
    target, the radiance at the point, has a zero footprint."""
    highlight = torch.arange(cornell_points.num_observations) % 2 == 0
    flagged = cornell_points.replace(obs_highlight=highlight.to(torch.uint8))
    batch = DRPointDataset(flagged, fraction=0.3, observed_targets="highlights")[
        torch.arange(0, 20_000, 3)
    ]
    observed = highlight[batch["observation"]]
    assert observed.any() and (~observed).any()
    assert not batch["footprint"][~observed].any()
    offset = torch.rand(len(batch["pixel"]), 2, generator=torch.Generator().manual_seed(3)) - 0.5
    footprint = batch["footprint"]
    moved = batch["direction"] + offset[:, :1] * footprint[:, 0] + offset[:, 1:] * footprint[:, 1]
    moved = moved / moved.norm(dim=1, keepdim=True)
    for c, camera in enumerate(cornell_scene.cameras):
        mine = (batch["camera"] == c) & observed
        _, expected = camera.rays((batch["pixel"][mine] + offset[mine]).double().numpy())
        np.testing.assert_allclose(moved[mine].numpy(), expected, atol=1e-6)


def test_view_dependent_objects_and_highlights_are_served_their_observed_radiance(cornell_points):
    """Where denoising is biased (a highlight, a glossy object's per-view planes) the target is
    the pixel's own radiance, unless asked otherwise."""
    highlight = torch.arange(cornell_points.num_observations) % 3 == 0
    kinds = dict(cornell_points.info.surfaces)
    kinds["tall_box"] = dataclasses.replace(kinds["tall_box"], kind=VIEW_DEPENDENT)
    flagged = cornell_points.replace(
        obs_highlight=highlight.to(torch.uint8),
        info=cornell_points.info.replace(surfaces=kinds),
    )
    obj = flagged.object_id.long()[flagged.obs_point]
    glossy = obj == flagged.object_names.index("tall_box")
    observed, denoised = flagged.obs_radiance, flagged.obs_denoised
    for targets, chosen in (
        ("view_dependent", highlight | glossy),
        ("highlights", highlight),
        ("none", torch.zeros_like(highlight)),
        ("all", torch.ones_like(highlight)),
    ):
        ds = DRPointDataset(flagged, fraction=0.5, observed_targets=targets)
        expected = torch.where(chosen[:, None], observed, denoised)
        assert torch.equal(ds.observation_targets(), expected)
        batch = ds[torch.arange(len(ds))]
        assert torch.equal(batch["radiance"], expected[batch["observation"]])
    assert (glossy & ~highlight).any() and not torch.equal(observed, denoised)
    message = "observed_targets must be one of 'none', 'highlights', 'view_dependent', 'all'"
    with pytest.raises(ValueError, match=message):
        DRPointDataset(flagged, observed_targets="raw")


def test_one_sample_matches_its_row_in_a_batch(dataset):
    batch = dataset[[3, 17, len(dataset) - 1]]
    sample = dataset[17]
    for name, value in sample.items():
        assert torch.equal(value, batch[name][1]), name
    assert torch.equal(dataset[-1]["observation"], batch["observation"][2])
    with pytest.raises(IndexError):
        dataset[len(dataset)]
    # Batches wrap (a batch drawn before a reselection shrank the set stays valid).
    n, m = len(dataset), dataset.num_observations
    wrapped = dataset[[n + 3, m + 5, -2]]["observation"]
    expected = dataset[[3, (m + 5) % n, n - 2]]["observation"]
    assert torch.equal(wrapped, expected)


def test_default_dataloader_collates_the_same_batches_as_the_fast_path(dataset):
    slow = torch.utils.data.DataLoader(dataset, batch_size=512, shuffle=False)
    fast = batch_loader(dataset, batch_size=512, shuffle=False)
    assert len(slow) == len(fast)
    for a, b in zip(slow, fast, strict=True):
        assert a.keys() == b.keys()
        for name in a:
            assert torch.equal(a[name], b[name]), name


def test_workers_cover_every_sample_once_per_epoch(dataset):
    loader = batch_loader(dataset, batch_size=1000, num_workers=2, persistent_workers=True)
    everything = torch.arange(len(dataset))
    first = _observations(loader)
    second = _observations(loader)
    expected = dataset[everything]["observation"]
    assert torch.equal(first.sort().values, expected.sort().values)
    assert torch.equal(second.sort().values, expected.sort().values)
    assert not torch.equal(first, second)  # a new permutation every epoch


@pytest.mark.parametrize("drop_last", [False, True])
def test_workers_fetching_several_batches_at_once_yield_the_same_batches(dataset, drop_last):
    plain = batch_loader(dataset, batch_size=1000, seed=7, drop_last=drop_last)
    workers = batch_loader(
        dataset, batch_size=1000, seed=7, drop_last=drop_last, num_workers=2, batches_per_fetch=3
    )
    a, b = list(plain), list(workers)
    assert len(a) == len(b) == len(plain) == len(workers)
    assert all(len(batch["observation"]) == 1000 for batch in a[:-1])
    assert (len(a[-1]["observation"]) == 1000) or not drop_last
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x["observation"], y["observation"])
        assert torch.equal(x["radiance"], y["radiance"])


@pytest.mark.parametrize("fast", [False, True])
def test_reselection_reaches_persistent_workers(cornell_points, fast):
    ds = DRPointDataset(cornell_points, fraction=0.1)
    if fast:
        loader = batch_loader(ds, batch_size=2048, num_workers=2, persistent_workers=True)
    else:
        loader = torch.utils.data.DataLoader(
            ds, batch_size=2048, shuffle=True, num_workers=2, persistent_workers=True
        )
    before = _observations(loader)
    brightness = ds.observation_values([view.radiance for view in cornell_points.views])
    assert brightness.shape == (cornell_points.num_observations,)
    changed = ds.reselect(-brightness)  # the dimmest points now
    assert changed > 0.9
    after = _observations(loader)
    point = cornell_points.obs_point
    assert ds.selected_points[point[after]].all()
    assert not ds.selected_points[point[before]].all()
    assert torch.equal(after.sort().values, ds[torch.arange(len(ds))]["observation"].sort().values)


def test_per_camera_batches_split_the_set(dataset):
    seen = []
    for camera, batch in dataset.per_camera():
        assert (batch["camera"] == camera).all()
        seen.append(batch["observation"])
    everything = dataset[torch.arange(len(dataset))]["observation"]
    assert torch.equal(torch.cat(seen).sort().values, everything.sort().values)


def test_bytes_per_observation(dataset, cornell_points):
    # The 72-byte sample row, the selection tables and each point's geometry and irradiance.
    assert dataset.nbytes() / cornell_points.num_observations <= 120


def test_batches_carry_their_points_geometry_and_direct_irradiance(dataset, cornell_points):
    batch = dataset[torch.arange(0, len(dataset), 7)]
    point = batch["point"]
    assert torch.equal(batch["position"], cornell_points.position[point])
    assert torch.equal(batch["normal"], cornell_points.normal[point])
    assert torch.equal(batch["light_irradiance"], cornell_points.irradiance[point])
    torch.testing.assert_close(batch["irradiance"], cornell_points.irradiance[point].sum(1))


def test_the_selection_round_trips_through_state_dict(cornell_points):
    first = DRPointDataset(cornell_points, fraction=0.1)
    first.reselect(cornell_points.obs_pixel[:, 0])
    resumed = DRPointDataset(cornell_points, fraction=0.1)
    assert not torch.equal(resumed.selected_points, first.selected_points)
    resumed.load_state_dict(first.state_dict())
    assert torch.equal(resumed.selected_points, first.selected_points)
    assert len(resumed) == len(first)
    other = first.state_dict()
    other["selected_points"] = other["selected_points"][:-1]
    with pytest.raises(ValueError, match="another Dataset"):
        resumed.load_state_dict(other)


def test_a_dataset_from_a_file_without_views_works_per_camera_as_in_process(
    cornell_points, tmp_path
):
    """``drprep preprocess`` saves no per-pixel buffers: every per-camera feature of the
    Dataset and of the reselection hook must work from that file as from the points in
    memory."""
    from drprep_torch.training.reselection import ReselectOnPlateau

    path = cornell_points.save(tmp_path / "points.safetensors", views=False)
    loaded, live = DRPointDataset(DRPoints.load(path), 0.1), DRPointDataset(cornell_points, 0.1)
    assert loaded.num_cameras == live.num_cameras == 3
    assert loaded.image_shapes == live.image_shapes == [(256, 256)] * 3
    for c in range(3):
        a, b = loaded.camera_samples(c), live.camera_samples(c)
        assert a["camera"].numel() > 0 and all(torch.equal(a[k], b[k]) for k in b)
    assert [c for c, _ in loaded.per_camera()] == [0, 1, 2]
    renders = [view.radiance for view in cornell_points.views]
    assert torch.equal(loaded.render_at_observations(renders), live.render_at_observations(renders))
    hooks = [ReselectOnPlateau(ds, lambda: renders, patience=1) for ds in (loaded, live)]
    assert hooks[0].full_image_loss(renders) == hooks[1].full_image_loss(renders)
    for hook in hooks:
        assert hook.step() is False and hook.step() is True  # a plateau: reselects
    assert torch.equal(loaded.selected_points, live.selected_points)
    resumed = DRPointDataset(DRPoints.load(path), 0.1)
    resumed.load_state_dict(loaded.state_dict())
    assert torch.equal(resumed.selected_points, live.selected_points)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank(rank: int, world: int, port: int, path: str, out: str) -> None:
    import torch.distributed as dist

    dist.init_process_group(
        "gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world
    )
    try:
        ds = DRPointDataset(DRPoints.load(path), fraction=0.1)
        torch_sampler = torch.utils.data.DistributedSampler(ds, shuffle=True, seed=3)
        plain = torch.utils.data.DataLoader(ds, batch_size=256, sampler=torch_sampler)
        ours = batch_loader(ds, batch_size=256, num_workers=1)  # rank and world from the group
        torch.save(
            {"torch": _observations(plain), "ours": _observations(ours), "count": len(ds)},
            os.path.join(out, f"rank{rank}.pt"),
        )
        dist.barrier()
    finally:
        dist.destroy_process_group()


def test_two_gloo_ranks_get_disjoint_shards_that_cover_the_set(cornell_points, tmp_path):
    path = cornell_points.save(tmp_path / "points.safetensors")
    mp.spawn(_rank, args=(2, _free_port(), str(path), str(tmp_path)), nprocs=2, join=True)
    shards = [torch.load(tmp_path / f"rank{r}.pt") for r in range(2)]
    count = shards[0]["count"]
    reference = DRPointDataset(cornell_points, fraction=0.1)
    everything = set(reference[torch.arange(len(reference))]["observation"].tolist())
    assert count == len(everything)
    for kind in ("torch", "ours"):
        a, b = (set(s[kind].tolist()) for s in shards)
        padding = (-count) % 2
        assert len(a & b) <= padding, kind  # disjoint but for the padding
        assert a | b == everything, kind
        assert len(shards[0][kind]) == len(shards[1][kind]), kind


def test_batch_sampler_rereads_the_length_every_epoch():
    data = list(range(10))
    sampler = DRPointBatchSampler(data, batch_size=4, shuffle=False)
    assert [b.tolist() for b in sampler] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    data.extend(range(10, 13))
    assert len(sampler) == 4 and sum(len(b) for b in sampler) == 13
    dropped = DRPointBatchSampler(data, batch_size=4, drop_last=True, shuffle=False)
    assert len(dropped) == 3 and all(len(b) == 4 for b in dropped)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_batches_are_gathered_on_the_requested_device(cornell_points):
    ds = DRPointDataset(cornell_points, fraction=0.1, device="cuda")
    batch = ds[torch.arange(64)]
    assert all(value.device.type == "cuda" for value in batch.values())
    cpu = DRPointDataset(cornell_points, fraction=0.1)[torch.arange(64)]
    for name in batch:
        torch.testing.assert_close(batch[name].cpu(), cpu[name])
