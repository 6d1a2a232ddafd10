"""ReselectOnPlateau: a stalled full-image loss re-renders and reselects (the paper's step 7)."""

from __future__ import annotations

import pytest
import torch

from drprep_torch.stages.selection import SelectionConfig, select
from drprep_torch.training.dataset import DRPointDataset
from drprep_torch.training.reselection import ReselectOnPlateau


class CountingRender:
    def __init__(self, images):
        self.images = images
        self.calls = 0

    def __call__(self):
        self.calls += 1
        return self.images


def _column_images(points):
    """Renders whose luminance at a pixel is its column: rank by x."""
    images = []
    for view in points.views:
        h, w = view.shape
        images.append(torch.arange(w, dtype=torch.float32)[None, :, None].expand(h, w, 3))
    return images


def test_fires_after_patience_steps_without_improvement(cornell_points):
    ds = DRPointDataset(cornell_points, fraction=0.1)
    render = CountingRender(_column_images(cornell_points))
    hook = ReselectOnPlateau(ds, render, patience=3, min_delta=1e-3, delta_mode="abs")
    fired = [hook.step(loss) for loss in [5.0, 4.0, 3.9995, 3.9991, 3.9990, 2.0, 2.0]]
    assert fired == [False, False, False, False, True, False, False]
    assert render.calls == 1
    (record,) = hook.history
    assert record.step == 5 and record.loss == pytest.approx(3.999) and record.best_loss == 4.0
    assert "3 losses" in record.reason
    assert 0 < record.changed <= 1 and record.samples == len(ds)


def _at_observations(points, images):
    """``(M, 3)`` each observation's pixel of its camera's image, read through ``obs_pixel``."""
    xy = points.obs_pixel.floor().long()
    stacked = torch.stack([image for image in images])  # every fixture camera is one size
    return stacked[points.obs_camera.long(), xy[:, 1], xy[:, 0]]


def test_reselects_by_the_render_luminance_like_the_selection_stage(cornell_points):
    ds = DRPointDataset(cornell_points, fraction=0.2)
    images = _column_images(cornell_points)
    hook = ReselectOnPlateau(ds, lambda: images, patience=1)
    hook.reselect()
    radiance = _at_observations(cornell_points, images)
    expected = select(cornell_points, SelectionConfig(fraction=0.2), radiance=radiance)
    assert torch.equal(ds.selected_points, expected.selected)
    # Ranking by the render's luminance is ranking by column here: within each object, no
    # unselected point scores above a selected one.
    score = expected.score
    for o in cornell_points.object_id.unique():
        mine = cornell_points.object_id == o
        chosen, rest = score[mine & expected.selected], score[mine & ~expected.selected]
        if rest.numel():
            assert chosen.min() >= rest.max()


def test_equal_scores_are_ranked_by_point_index_whatever_their_order_of_arrival(cornell_points):
    """A flat render ties every point of equal coverage: the lower point index wins, and the
    selection does not depend on how the values were computed or batched."""
    ds = DRPointDataset(cornell_points, fraction=0.1)
    flat = [torch.ones_like(image) for image in _column_images(cornell_points)]
    ReselectOnPlateau(ds, lambda: flat, patience=1).reselect()
    expected = select(
        cornell_points,
        SelectionConfig(fraction=0.1),
        radiance=torch.ones(cornell_points.num_observations, 3),
    )
    assert torch.equal(ds.selected_points, expected.selected)
    for o in cornell_points.object_id.unique():
        mine = torch.nonzero(cornell_points.object_id == o).squeeze(1)
        score = expected.score[mine]
        best = mine[score == score.max()]
        chosen = mine[expected.selected[mine]]
        if len(best) >= len(chosen):  # the ties fill the share: the lowest indices win
            assert torch.equal(chosen, best[: len(chosen)])


def test_reselects_where_the_render_is_most_wrong(cornell_points):
    ds = DRPointDataset(cornell_points, fraction=0.01)
    wrong = cornell_points.object_id == cornell_points.object_names.index("red_wall")
    target_images = [view.radiance.clone() for view in cornell_points.views]
    renders = []
    for c, image in enumerate(target_images):
        index, row, column = cornell_points.observations_in(c)
        image[row, column] = cornell_points.obs_denoised[index]
        bad = wrong[cornell_points.obs_point[index]]
        image[row[bad], column[bad]] += 1.0  # the model is wrong on the red wall only
        renders.append(image)
    hook = ReselectOnPlateau(ds, lambda: renders, patience=1, rank_by="error", fraction=0.5)
    hook.reselect()
    red = ds.selected_points & wrong
    assert int(red.sum()) == -(-int(wrong.sum()) // 2)  # half the red wall, by error
    # Elsewhere the error is zero: the rest of each object's half is chosen by index order.
    assert ds.selected_points.sum() > red.sum()


def test_stops_after_max_reselections(cornell_points):
    ds = DRPointDataset(cornell_points, fraction=0.1)
    render = CountingRender(_column_images(cornell_points))
    hook = ReselectOnPlateau(ds, render, patience=1, max_reselections=2)
    fired = [hook.step(loss) for loss in [1.0, 1.0, 0.5, 0.5, 0.2, 0.2, 0.2]]
    assert fired == [False, True, False, True, False, False, False] and render.calls == 2
    assert hook.exhausted


def test_a_reselection_that_brought_nothing_is_not_repeated(cornell_points):
    """At the fit's floor the loss only fluctuates by the render's noise (well under the 1 %
    relative default): one reselection, then no more."""
    ds = DRPointDataset(cornell_points, fraction=0.1)
    render = CountingRender(_column_images(cornell_points))
    hook = ReselectOnPlateau(ds, render, patience=2)
    noise = torch.Generator().manual_seed(0)
    losses = 1.0 + 0.002 * torch.randn(40, generator=noise)
    fired = [hook.step(loss) for loss in losses]
    assert sum(fired) == 1 and render.calls == 1


def test_computes_the_full_image_loss_itself_every_few_steps(cornell_points):
    ds = DRPointDataset(cornell_points, fraction=0.1)
    targets = [
        cornell_points.paint(c, ds.observation_targets(), torch.zeros(*view.shape, 3))
        for c, view in enumerate(cornell_points.views)
    ]
    assert ReselectOnPlateau(ds, lambda: targets).full_image_loss(targets) == 0.0
    shifted = [image + 0.1 for image in targets]
    render = CountingRender(shifted)
    hook = ReselectOnPlateau(ds, render, patience=2, check_every=3)
    fired = [hook.step() for _ in range(9)]
    assert render.calls == 3 and hook.steps == 3
    assert hook.last_loss == pytest.approx(3 * 0.1**2, rel=1e-5)  # every weight, all three channels
    assert fired == [False] * 8 + [True]  # losses 0.03, 0.03, 0.03: a plateau of two


def test_state_round_trips(cornell_points):
    ds = DRPointDataset(cornell_points, fraction=0.1)
    hook = ReselectOnPlateau(ds, lambda: _column_images(cornell_points), patience=2)
    for loss in [3.0, 3.0, 3.0]:
        hook.step(loss)
    other = ReselectOnPlateau(ds, lambda: [], patience=2)
    other.load_state_dict(hook.state_dict())
    assert other.history == hook.history and other.best == 3.0 and other.steps == 3


def test_bad_arguments_are_refused(cornell_points):
    ds = DRPointDataset(cornell_points, fraction=0.1)
    with pytest.raises(ValueError, match="rank_by"):
        ReselectOnPlateau(ds, list, rank_by="brightness")
    with pytest.raises(ValueError, match="fraction"):
        ReselectOnPlateau(ds, list, fraction=0.0)
    with pytest.raises(ValueError, match="fraction"):
        ds.reselect(torch.ones(cornell_points.num_observations), fraction=2.0)
    with pytest.raises(ValueError, match="non-finite"):
        ReselectOnPlateau(ds, list).step(float("nan"))
    with pytest.raises(ValueError, match="renders"):
        ReselectOnPlateau(ds, lambda: []).reselect()
    small = [torch.zeros(8, 8, 3) for _ in cornell_points.views]
    with pytest.raises(ValueError, match="render of camera cam0 has shape"):
        ReselectOnPlateau(ds, lambda: small).reselect()
