"""Selection: per object the top p% by camera-weighted mean luminance (the paper's step 6),
or by the stored irradiance, or within each cell of the object."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from drprep_torch.stages.selection import (
    SelectionConfig,
    select,
    selected_counts,
    selection_groups,
    selection_scores,
    texel_sizes,
    top_fraction_per_object,
)


def _with_luminance(points, per_observation: torch.Tensor):
    """Grey observations of the given luminance (R = G = B = Y)."""
    return points.replace(obs_denoised=per_observation[:, None].repeat(1, 3).float())


@pytest.mark.parametrize("fraction", [0.01, 0.1, 0.2, 0.3, 1.0])
def test_each_object_keeps_its_brightest_fraction(cornell_points, fraction, rng):
    values = torch.from_numpy(rng.uniform(0.5, 2.0, cornell_points.num_observations))
    points = select(_with_luminance(cornell_points, values), SelectionConfig(fraction=fraction))
    cameras = len(points.views)
    obs_point = points.obs_point.numpy()
    counted = ~points.obs_mixed.numpy()  # mixed pixels are no target and do not count
    n = points.num_points
    seen = np.bincount(obs_point, counted, minlength=n)
    total = np.bincount(obs_point, values.numpy() * counted, minlength=n)
    expected_score = total / np.maximum(seen, 1) * seen / cameras
    np.testing.assert_allclose(points.score.numpy(), expected_score, rtol=1e-5)
    objects = points.object_id.numpy()
    for o in np.unique(objects):
        members = np.flatnonzero(objects == o)
        keep = math.ceil(len(members) * fraction - 1e-9)
        chosen = members[points.selected.numpy()[members]]
        assert len(chosen) == keep
        threshold = expected_score[chosen].min()
        rest = np.setdiff1d(members, chosen)
        assert (expected_score[rest] <= threshold + 1e-6).all()


def test_points_seen_by_every_camera_rank_above_equally_bright_ones(cornell_points):
    points = _with_luminance(cornell_points, torch.ones(cornell_points.num_observations))
    points = points.replace(obs_mixed=torch.zeros_like(points.obs_mixed))
    scores = selection_scores(points)
    counts = points.obs_count
    assert counts.max() > counts.min()
    assert scores[counts == counts.max()].min() > scores[counts < counts.max()].max()
    flat = selection_scores(points, SelectionConfig(camera_weight=0.0))
    torch.testing.assert_close(flat, torch.ones_like(flat))


def test_ties_go_to_the_lower_index_and_repeat_exactly():
    scores = torch.tensor([1.0, 2.0, 2.0, 2.0, 1.0, 5.0, 5.0, 5.0, 5.0, 5.0])
    objects = torch.tensor([0, 0, 0, 0, 0, 1, 1, 1, 1, 1], dtype=torch.int32)
    chosen = top_fraction_per_object(scores, objects, 0.4)
    assert torch.nonzero(chosen).squeeze(1).tolist() == [1, 2, 5, 6]
    assert torch.equal(chosen, top_fraction_per_object(scores, objects, 0.4))


def test_fraction_rounding_is_exact_for_round_numbers():
    objects = torch.zeros(10, dtype=torch.int32)
    assert int(top_fraction_per_object(torch.rand(10), objects, 0.3).sum()) == 3
    assert int(top_fraction_per_object(torch.rand(10), objects, 0.01).sum()) == 1


def test_an_object_without_direct_light_is_reported_with_zero_counts(cornell_points):
    counts = selected_counts(select(cornell_points, SelectionConfig(fraction=0.1)))
    assert counts["ceiling"] == {"points": 0, "selected_points": 0, "selected_observations": 0}
    assert counts["floor"]["selected_points"] == math.ceil(counts["floor"]["points"] * 0.1 - 1e-9)
    assert counts["floor"]["selected_observations"] >= counts["floor"]["selected_points"]


def test_nan_values_never_win_a_place(cornell_points):
    values = torch.ones(cornell_points.num_observations)
    values[::7] = float("nan")
    scores = selection_scores(_with_luminance(cornell_points, values))
    assert torch.isfinite(scores).all()


@pytest.mark.parametrize("fraction", [0.0, -0.1, 1.5])
def test_bad_fractions_are_refused(fraction):
    with pytest.raises(ValueError, match="fraction"):
        SelectionConfig(fraction=fraction)


def test_points_seen_only_through_mixed_pixels_score_zero(cornell_points):
    bright = torch.full((cornell_points.num_observations,), 100.0)
    scores = selection_scores(_with_luminance(cornell_points, bright))
    unmixed = torch.bincount(
        cornell_points.obs_point, (~cornell_points.obs_mixed).double(), cornell_points.num_points
    )
    mixed_only = unmixed == 0
    assert mixed_only.any() and (scores[mixed_only] == 0).all() and (scores[~mixed_only] > 0).all()
    counted = selection_scores(
        _with_luminance(cornell_points, bright), SelectionConfig(count_mixed=True)
    )
    assert (counted > 0).all()


def _reflectance_estimate(points) -> torch.Tensor:
    """``(N,)`` pi times each point's mean denoised luminance over its direct irradiance."""
    from drprep_torch.colour import luminance

    n = points.num_points
    total = torch.zeros(n, dtype=torch.float64).index_add_(
        0, points.obs_point, luminance(points.obs_denoised).double()
    )
    mean = total / torch.bincount(points.obs_point, minlength=n).clamp(min=1)
    return math.pi * mean / luminance(points.irradiance.sum(1)).double().clamp(min=1e-12)


def _dark_share(points, selected, name: str) -> float:
    """Of an object's selected points, the share darker than its median reflectance."""
    mine = points.object_id == points.object_names.index(name)
    rho = _reflectance_estimate(points)
    dark = mine & (rho < rho[mine].median())
    return float((selected & dark).sum() / (selected & mine).sum())


@pytest.mark.parametrize("name", ["floor", "wall", "box"])
def test_irradiance_ranks_dark_and_light_texels_alike(textured_points, name):
    """The paper's luminance rule keeps a texture's light texels under the most light; the
    stored irradiance does not see the reflectance, so about half the kept points are dark.
    (The floor's and the wall's luminance picks are 3 % and 8 % dark. The box's are 15 %:
    "dark" is below the object's median of the denoised radiance over the direct irradiance,
    and on its shaded faces the indirect light lifts that ratio, and with it the median.)"""
    by_luminance = select(textured_points, SelectionConfig(fraction=0.1))
    by_irradiance = select(textured_points, SelectionConfig(fraction=0.1, rank_by="irradiance"))
    assert _dark_share(textured_points, by_luminance.selected, name) < 0.2
    assert 0.4 < _dark_share(textured_points, by_irradiance.selected, name) < 0.65


def test_irradiance_scores_are_the_stored_irradiance_times_camera_coverage(cornell_points):
    points = cornell_points
    scores = selection_scores(points, SelectionConfig(rank_by="irradiance"))
    y = points.irradiance.sum(1).double() @ torch.tensor([0.2126, 0.7152, 0.0722]).double()
    seen = torch.bincount(points.obs_point[~points.obs_mixed], minlength=points.num_points)
    expected = torch.where(seen > 0, y, 0.0) * seen / points.num_cameras
    torch.testing.assert_close(scores.double(), expected, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("fraction", [0.1, 0.02])
def test_coverage_keeps_points_in_every_cell_of_every_object(textured_points, fraction):
    config = SelectionConfig(fraction=fraction, rank_by="coverage")
    points = select(textured_points, config)
    groups = selection_groups(points.position, points.object_id, config)
    assert groups.max() + 1 > 4 * len(torch.unique(points.object_id))  # cells, not objects
    cells_with_points = torch.unique(groups)
    assert torch.equal(torch.unique(groups[points.selected]), cells_with_points)
    # Each cell keeps its ceil(fraction * n): the total stays near the fraction asked.
    counts = torch.bincount(groups).double()
    expected = torch.ceil(counts * fraction - 1e-9).sum()
    assert int(points.selected.sum()) == int(expected)
    assert points.selected.float().mean() < fraction * 1.35
    # A cell holds one object's points only.
    for cell in cells_with_points[:50].tolist():
        assert len(torch.unique(points.object_id[groups == cell])) == 1
    for name in ("floor", "wall"):
        assert 0.4 < _dark_share(points, points.selected, name) < 0.6


def test_coverage_cells_of_a_given_size_are_that_size(textured_points):
    config = SelectionConfig(fraction=0.1, rank_by="coverage", cell_size=0.25)
    groups = selection_groups(textured_points.position, textured_points.object_id, config)
    for cell in torch.unique(groups)[:200].tolist():
        spread = textured_points.position[groups == cell]
        assert float((spread.max(0).values - spread.min(0).values).max()) <= 0.25 + 1e-6


def test_coverage_cells_of_a_number_of_texels_are_that_many_of_each_objects_texels(
    textured_points,
):
    """The floor's wood bitmap is 256 texels over its 3 m, tiled 1.5 times; the box's
    checkerboard has no texels, so the box keeps the default cells."""
    config = SelectionConfig(fraction=0.1, rank_by="coverage", cell_texels=8)
    texel = texel_sizes(textured_points.info.materials, textured_points.object_names)
    groups = selection_groups(textured_points.position, textured_points.object_id, config, texel)
    floor = textured_points.object_id == textured_points.object_names.index("floor")
    box = textured_points.object_id == textured_points.object_names.index("box")

    def cells(mask, **settings):  # the partition of ``mask``'s points, numbered alike
        config = SelectionConfig(fraction=0.1, rank_by="coverage", **settings)
        found = selection_groups(textured_points.position, textured_points.object_id, config)
        return torch.unique(found[mask], return_inverse=True)[1]

    edge = 8 * 3.0 / (1.5 * 256)
    _, on_floor = torch.unique(groups[floor], return_inverse=True)
    assert torch.equal(on_floor, cells(floor, cell_size=edge))
    assert not torch.equal(on_floor, cells(floor))  # not the default cells
    assert int(on_floor.max()) + 1 > 100
    _, on_box = torch.unique(groups[box], return_inverse=True)
    assert torch.equal(on_box, cells(box))
    selected = select(textured_points, config).selected
    assert torch.equal(torch.unique(groups[selected]), torch.unique(groups))


def test_a_coverage_dataset_reselects_within_its_cells(textured_points, rng):
    from drprep_torch import DRPointDataset

    ds = DRPointDataset(textured_points, fraction=0.05, rank_by="coverage")
    assert ds.selection.rank_by == "coverage"
    groups = selection_groups(textured_points.position, textured_points.object_id, ds.selection)
    values = torch.from_numpy(rng.uniform(0, 1, textured_points.num_observations)).float()
    ds.reselect(values)
    assert torch.equal(torch.unique(groups[ds.selected_points]), torch.unique(groups))


@pytest.mark.parametrize(
    ("field", "value"),
    [("rank_by", "brightness"), ("cell_size", 0.0), ("cell_samples", 0), ("cell_texels", -1)],
)
def test_bad_rank_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        SelectionConfig(**{field: value})


def test_a_cell_is_a_length_or_a_number_of_texels_not_both():
    with pytest.raises(ValueError, match="cell_size or cell_texels"):
        SelectionConfig(rank_by="coverage", cell_size=0.1, cell_texels=4)


def test_the_command_line_offers_exactly_the_selection_rules():
    from drprep_torch import cli_arguments
    from drprep_torch.stages.selection import RANK_BY

    assert cli_arguments.RANK_BY == RANK_BY
