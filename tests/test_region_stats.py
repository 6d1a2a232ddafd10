"""Region statistics and colour on hand-made numbers."""

from __future__ import annotations

import math

import pytest
import torch

from drprep_torch.colour import chromaticity, luminance
from drprep_torch.region_stats import region_statistics


def test_region_statistics_on_hand_made_numbers():
    rgb = torch.tensor([[1.0, 1.0, 1.0], [3.0, 3.0, 3.0]])
    reference = torch.tensor([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    stats = region_statistics(rgb, reference, luminance_scale=2.0)
    assert stats["pixels"] == 2
    assert stats["max"] == pytest.approx(6.0) and stats["min"] == pytest.approx(2.0)
    assert stats["mean"] == pytest.approx(4.0) and stats["std"] == pytest.approx(2.0)
    # The error against the reference: 0 and 6 - 4.
    assert stats["rmse"] == pytest.approx(math.sqrt((0.0 + 4.0) / 2.0))
    assert (stats["x"], stats["y"]) == pytest.approx((0.3127, 0.3290), abs=1e-4)  # D65 white
    # relMSE: errors 0 and (6 - 4)^2 / (4^2 + eps); PSNR: peak 4, MSE (0 + 4) / 2.
    assert stats["relmse"] == pytest.approx(0.5 * 4.0 / (16.0 + 1e-4))
    assert stats["psnr"] == pytest.approx(10 * math.log10(16.0 / 2.0))


def test_empty_region_and_bad_shapes():
    stats = region_statistics(torch.zeros(0, 3))
    assert stats["pixels"] == 0 and math.isnan(stats["mean"])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        region_statistics(torch.zeros(4))


def test_luminance_and_chromaticity_of_the_rec709_primaries():
    primaries = torch.eye(3, dtype=torch.float64)
    assert luminance(primaries, 10.0).tolist() == pytest.approx([2.126, 7.152, 0.722])
    xy = chromaticity(primaries)
    expected = [[0.64, 0.33], [0.30, 0.60], [0.15, 0.06]]
    assert xy.tolist() == [pytest.approx(e, abs=1e-3) for e in expected]
    # Unbounded radiance keeps its chromaticity.
    assert chromaticity(torch.tensor([5e4, 2e4, 1e4])).tolist() == pytest.approx(
        chromaticity(torch.tensor([5.0, 2.0, 1.0])).tolist(), abs=1e-6
    )


def test_grouped_statistics_equal_the_statistics_of_each_region(rng):
    from drprep_torch.region_stats import grouped_region_statistics

    rgb = torch.from_numpy(rng.gamma(2.0, 0.3, (500, 3)))
    reference = rgb * torch.from_numpy(rng.uniform(0.8, 1.2, (500, 1)))
    labels = torch.from_numpy(rng.integers(0, 4, 500))
    labels[labels == 2] = 3  # region 2 is empty
    grouped = grouped_region_statistics(rgb, labels, 4, reference, 1.5)
    for r, stats in enumerate(grouped):
        alone = region_statistics(rgb[labels == r], reference[labels == r], 1.5)
        assert stats.keys() == alone.keys()
        for key, value in alone.items():
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(stats[key]), (r, key)
            else:
                assert stats[key] == pytest.approx(value, rel=1e-9, abs=1e-12), (r, key)
    assert grouped[2]["pixels"] == 0


def test_the_union_of_the_regions_is_the_statistics_of_all_their_pixels(rng):
    from drprep_torch.region_stats import grouped_region_statistics

    rgb = torch.from_numpy(rng.gamma(2.0, 0.3, (500, 3)))
    reference = rgb * torch.from_numpy(rng.uniform(0.8, 1.2, (500, 1)))
    labels = torch.from_numpy(rng.integers(0, 4, 500))
    labels[labels == 2] = 3  # an empty region changes nothing
    rgb[labels == 1] *= 5.0  # regions of different means: their spread counts too
    grouped = grouped_region_statistics(rgb, labels, 4, reference, 1.5, union=True)
    assert len(grouped) == 5
    whole = region_statistics(rgb, reference, 1.5)
    assert grouped[4].keys() == whole.keys()
    for key, value in whole.items():
        assert grouped[4][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    without = grouped_region_statistics(rgb, labels, 4, reference, 1.5)
    assert grouped[:4] == without
