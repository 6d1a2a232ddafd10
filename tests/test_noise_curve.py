"""The noise curve: one pixel's noise by how much direct light a point has and which lights
give it, measured from the own pixels against the other views and checked against the
fixtures' 1024 spp references."""

from __future__ import annotations

import numpy as np
import torch

from drprep_torch.colour import luminance
from drprep_torch.imageio import read_exr
from drprep_torch.scene import AreaLight
from drprep_torch.stages.neighbourhoods import NeighbourTables
from drprep_torch.stages.noise_curve import (
    NoiseCurve,
    fit_noise_curve,
    log_noise_at,
    point_noise,
    sampled_share,
)
from drprep_torch.stages.surface_kinds import fit_donors, surface_statistics


def test_the_share_is_that_of_the_area_lights():
    irradiance = torch.tensor(
        [[[1.0, 1.0, 1.0], [3.0, 3.0, 3.0]], [[0.0, 0.0, 0.0], [2.0, 2.0, 2.0]],
         [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]
    )  # fmt: skip
    got = sampled_share(irradiance, torch.tensor([True, False]))
    torch.testing.assert_close(got, torch.tensor([0.25, 0.0, 0.0], dtype=torch.float64))


def test_the_curve_interpolates_in_log_irradiance_and_in_the_share():
    curve = NoiseCurve(
        levels=torch.tensor([[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]], dtype=torch.float64),
        shares=torch.tensor([[0.2, 0.6], [0.5, 0.5]], dtype=torch.float64),
        values=torch.tensor(
            [[[0.4, 0.1, 0.1], [1.6, 0.4, 0.4]], [[0.2, 0.2, 0.2], [0.2, 0.2, 0.2]]],
            dtype=torch.float64,
        ),
    )
    obj = torch.tensor([0, 0, 0, 0, 0, 1])
    irradiance = torch.tensor([1.0, np.exp(0.5), np.exp(0.5), np.exp(5.0), np.exp(-3.0), 7.0])
    share = torch.tensor([0.2, 0.2, 0.4, 0.9, 0.0, 0.1])
    got = log_noise_at(curve, obj, irradiance, share)
    # geometric means between bins: 0.2 between 0.4 and 0.1; at share 0.4, between 0.2 and 0.8
    expected = torch.tensor([0.4, 0.2, 0.4, 0.4, 0.4, 0.2], dtype=torch.float64)
    torch.testing.assert_close(got, expected)


def test_every_point_reads_the_curve_once_in_chunks(rng):
    """Per point, over more points than one chunk holds, with its object's own curve."""
    curve = NoiseCurve(
        levels=torch.tensor([[0.0, 2.0], [-1.0, 1.0]], dtype=torch.float64),
        shares=torch.tensor([[0.0, 1.0], [0.3, 0.7]], dtype=torch.float64),
        values=torch.tensor(
            [[[0.1, 0.05], [0.4, 0.2]], [[0.3, 0.3], [0.03, 0.01]]], dtype=torch.float64
        ),
    )
    n = (1 << 20) + 7
    object_id = torch.from_numpy(rng.integers(0, 2, n)).int()
    irradiance = torch.from_numpy(rng.uniform(0.1, 10.0, n))
    share = torch.from_numpy(rng.uniform(0.0, 1.0, n))
    # At bins' centres, in the first chunk and past it: the table's own values.
    object_id[0], irradiance[0], share[0] = 0, 1.0, 0.0
    object_id[-1], irradiance[-1], share[-1] = 1, float(np.e), 0.7
    got = point_noise(curve, object_id, irradiance, share)
    torch.testing.assert_close(got[[0, -1]], torch.tensor([0.1, 0.01], dtype=torch.float64))
    for k in (0, 1):
        mine = object_id == k
        expected = log_noise_at(curve, object_id[mine].long(), irradiance[mine], share[mine])
        torch.testing.assert_close(got[mine], expected, rtol=0, atol=0)
    assert got.dtype == torch.float64 and bool((got > 0).all())


def test_a_known_noise_comes_back_by_irradiance_and_share(rng):
    """Deviations drawn with a variance that falls with the irradiance and rises 4x with the
    share: the fitted curve gives it back within 15 % in every bin's centre."""
    n = 60_000
    level = torch.from_numpy(rng.uniform(-2.0, 1.0, n))
    share = torch.from_numpy(rng.uniform(0.0, 1.0, n))

    def truth(level, share):
        return 0.02 * torch.exp(-0.5 * level) * (1.0 + 3.0 * share)

    deviation = (torch.from_numpy(rng.standard_normal(n)) * truth(level, share).sqrt()).abs()
    seen = torch.from_numpy(rng.uniform(size=n) < 0.7)
    obj = torch.zeros(n, dtype=torch.int64)
    fallback = torch.tensor([1.0], dtype=torch.float64)
    curve = fit_noise_curve(
        obj, level, share, seen, deviation[seen], fallback, torch.ones(1, dtype=torch.float64)
    )
    at_level = curve.levels[0][None, :].expand(4, -1).reshape(-1)
    at_share = curve.shares[0][:, None].expand(-1, 8).reshape(-1)
    got = log_noise_at(curve, torch.zeros(32, dtype=torch.int64), at_level.exp(), at_share)
    ratio = got / truth(at_level, at_share)
    assert float((ratio - 1).abs().max()) < 0.15, ratio


def _truth(scene, points):
    """Per observation: the squared log error of the noisy pixel against the reference, and
    where it is measurable."""
    reference = torch.zeros(points.num_observations, dtype=torch.float64)
    for c, camera in enumerate(scene.cameras):
        mine = points.obs_camera == c
        xy = points.obs_pixel[mine].floor().long()
        image = torch.from_numpy(read_exr(camera.reference))
        reference[mine] = luminance(image[xy[:, 1], xy[:, 0]].double())
    observed = luminance(points.obs_radiance).double()
    usable = ~points.obs_mixed & ~points.obs_noisy & (reference > 1e-3) & (observed > 0)
    return (observed / reference.clamp(min=1e-12)).log().pow(2), usable


def _curves(scene, points, **settings):
    sampled = torch.tensor([isinstance(light, AreaLight) for light in scene.lights])
    share = sampled_share(points.irradiance, sampled)
    stats = surface_statistics(
        points, fit_donors(points), NeighbourTables.of(points), share=share, **settings
    )
    obj = points.object_id[points.obs_point].long()
    irradiance = luminance(points.irradiance.sum(dim=1)).double()[points.obs_point]
    at = share[points.obs_point]
    return obj, irradiance, at, log_noise_at(stats["noise_curve"], obj, irradiance, at)


def test_the_noise_follows_the_direct_irradiance(textured_scene, textured_points):
    """Each object's curve against the truth (the median squared log error of the noisy
    observations against the references) in the darkest and the brightest quarter of the
    object's direct irradiance: within 2x in both, and ordered alike; one level per object
    misses the floor's dark quarter by more than that."""
    points = textured_points
    truth, usable = _truth(textured_scene, points)
    obj, irradiance, _, predicted = _curves(textured_scene, points)
    one_level = surface_statistics(points, fit_donors(points), NeighbourTables.of(points))
    for k, name in enumerate(points.object_names):
        mine = usable & (obj == k)
        level = irradiance[mine].log()
        low, high = torch.quantile(level, torch.tensor([0.25, 0.75], dtype=torch.float64))
        quarters = [level <= low, level >= high]
        # The median of a squared normal deviate is 0.455 of its variance.
        true = [float(truth[mine][q].median()) / 0.455 for q in quarters]
        got = [float(predicted[mine][q].median()) for q in quarters]
        for t, g in zip(true, got, strict=True):
            assert 0.5 < g / t < 2.0, (name, true, got)
        assert (got[0] > got[1]) == (true[0] > true[1]), name
        if name == "floor":
            assert true[0] / float(one_level["log_noise"][k]) > 1.8


def test_the_noise_follows_which_lights_light_the_point(tiles):
    """On ``data/tiles`` (a point light and an area light) the noise at one irradiance
    depends on how much of it the area light gives, whose light is sampled. In the quarter of
    each object's observations with the lowest area-light share and the highest, the curve
    is within 2x of the truth (the floor and the column within 15 %); a curve in the
    irradiance alone tells the floor's high-share quarter 0.37 of its noise."""
    scene, points = tiles
    truth, usable = _truth(scene, points)
    obj, _, share, predicted = _curves(scene, points)
    *_, irradiance_only = _curves(scene, points, share_bins=1)
    for name in ("floor", "wall", "bricks", "column"):
        mine = usable & (obj == points.object_names.index(name))
        low, high = torch.quantile(share[mine], torch.tensor([0.25, 0.75], dtype=torch.float64))
        for quarter in (share[mine] <= low, share[mine] >= high):
            true = float(truth[mine][quarter].median()) / 0.455
            ratio = float(predicted[mine][quarter].median()) / true
            assert 0.5 < ratio < 2.0, (name, ratio)
            if name in ("floor", "column"):
                assert abs(ratio - 1) < 0.15, (name, ratio)
        if name == "floor":
            high_share = share[mine] >= high
            true = float(truth[mine][high_share].median()) / 0.455
            assert float(irradiance_only[mine][high_share].median()) / true < 0.5
