"""Selection: per object the top p% by camera-weighted mean luminance (the paper's step 6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from drprep_torch.stages.selection import (
    SelectionConfig,
    select,
    selected_counts,
    selection_scores,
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
