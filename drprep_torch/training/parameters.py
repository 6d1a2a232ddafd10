"""Per-key settings of a fit, and the smoothness prior of a texture.

A fit's learning rate and bounds may be given once for every fitted key or per key: a
roughness wants a smaller step and other bounds than a reflectance, a texture's texels the
same bounds as a reflectance. A texture seen by few selected rays is underdetermined where
no ray reads it; its smoothness prior, the mean squared difference of neighbouring texels,
ties those texels to the ones the rays do see.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TypeVar

import torch

from ..errors import is_count, is_real, shown

T = TypeVar("T")


def per_key(
    setting: T | Mapping[str, T],
    keys: Sequence[str],
    name: str,
    valid: Callable[[object], bool],
    expected: str,
    default: T,
) -> dict[str, T]:
    """``setting`` for every key: one value for all, or a mapping by key (keys it does not
    name take ``default``).

    Raises:
        ValueError: a value that is not ``valid`` (the message names ``name``, the key and
            ``expected``), or a mapping that names a key which is not fitted.
    """
    if not isinstance(setting, Mapping):
        if not valid(setting):
            raise ValueError(f"{name} must be {expected}, got {shown(setting)}")
        return dict.fromkeys(keys, setting)
    unknown = [k for k in setting if k not in keys]
    if unknown:
        raise ValueError(f"{name} names {unknown[0]!r}, which is not a fitted key {keys}")
    for key, value in setting.items():
        if not valid(value):
            raise ValueError(f"{name} of {key!r} must be {expected}, got {shown(value)}")
    return {k: setting.get(k, default) for k in keys}


def valid_rate(value: object) -> bool:
    return is_real(value) and float(value) > 0  # type: ignore[arg-type]


def valid_bounds(value: object) -> bool:
    return (
        isinstance(value, Sequence)
        and len(value) == 2
        and all(is_real(b) for b in value)
        and value[0] < value[1]
    )


def valid_levels(value: object) -> bool:
    return is_count(value) and int(value) >= 1  # type: ignore[call-overload]


def valid_weight(value: object) -> bool:
    return is_real(value) and float(value) >= 0  # type: ignore[arg-type]


def texture_smoothness(texels: torch.Tensor) -> torch.Tensor:
    """The mean squared difference of horizontally and vertically neighbouring texels of
    ``texels: (H, W, C)``, summed over the two directions: a scalar, differentiable."""
    if texels.dim() != 3:
        raise ValueError(f"a texture's texels are (H, W, C), got shape {tuple(texels.shape)}")
    total = texels.new_zeros(())
    if texels.shape[0] > 1:
        total = total + (texels[1:] - texels[:-1]).square().mean()
    if texels.shape[1] > 1:
        total = total + (texels[:, 1:] - texels[:, :-1]).square().mean()
    return total
