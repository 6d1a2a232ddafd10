"""The compiled kernels' shared exponential: math.exp's values, for an array at once."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drprep_torch.compiled import exp_in_place


def _exp(x: np.ndarray) -> np.ndarray:
    out = x.copy()
    exp_in_place(out, np.empty(len(x) + 5, np.int64))  # a buffer longer than needed
    return out


def test_it_is_the_exponential_to_two_ulp_over_the_range_weights_take(rng):
    x = -np.concatenate([rng.uniform(0, 700, 200_000), np.geomspace(1e-15, 50, 20_000)])
    assert np.max(np.abs(_exp(x) - np.exp(x)) / np.exp(x)) < 5e-16


@pytest.mark.parametrize("x", [0.0, -math.log(2), -1.0, -20 * math.log(2)])
def test_zero_and_powers_of_two_are_exact(x):
    assert _exp(np.array([x]))[0] == math.exp(x)


def test_a_vanishing_weight_stays_positive_and_negligible():
    tiny = _exp(np.array([-708.0, -745.0, -1e6, -np.inf]))
    assert np.all(tiny > 0) and np.all(tiny <= math.exp(-708.0) * (1 + 1e-15))


def test_it_is_monotone():
    x = np.linspace(-40.0, 0.0, 400_001)
    assert np.all(np.diff(_exp(x)) >= 0)
