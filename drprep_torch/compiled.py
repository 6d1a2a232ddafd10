"""What every compiled kernel (numba) shares: its options, and an exponential that LLVM
vectorises.

numba's ``math.exp`` is a call into the C library per value (without Intel's SVML, which
numba would otherwise use, there is no vectorised form), so a loop that takes one is never
vectorised and the call costs about half of a vectorised non-local means. :func:`exp_in_place`
is arithmetic only, for a whole array at once.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

#: Every kernel's options: released GIL (the engine's threads run kernels side by side),
#: cached on disk beside its module (:mod:`.stages.kernel_cache`), and IEEE arithmetic, so a
#: result does not depend on how LLVM chose to vectorise or reorder a sum.
NUMBA_OPTIONS: dict[str, Any] = {"nogil": True, "cache": True, "fastmath": False}

#: ln 2 in two parts (Cody and Waite): ``k * _LN2_HIGH`` is exact for the ``k`` that occur.
_LOG2_E = 1.4426950408889634
_LN2_HIGH = 6.93147180369123816490e-01
_LN2_LOW = 1.90821492927058770002e-10

#: Below this, ``exp`` is under 1e-307 and its value is taken as ``exp(-708)``.
_EXP_FLOOR = -708.0

#: 1 / k! for k = 2 ... 13: on ``|r| <= ln 2 / 2`` the series' remainder is under 1e-17.
_INVERSE_FACTORIALS = tuple(1.0 / math.factorial(k) for k in range(2, 14))


@numba.njit(**NUMBA_OPTIONS)
def exp_in_place(x, exponent_bits):
    """``x[:] = exp(x)`` for ``x: (n,) float64`` of values ``<= 0``, within 2 ulp of
    ``math.exp`` (``exp(0)`` is exactly 1; under 1e-307 the value is 3e-308, not smaller).

    ``exp(x) = 2^k exp(r)`` with ``k`` the integer nearest ``x / ln 2``: ``exp(r)`` is a
    polynomial and ``2^k`` is made in its bits, in ``exponent_bits: (>= n,) int64``, the
    caller's buffer (one allocation for many calls)."""
    n = len(x)
    bits = exponent_bits[:n]
    c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12, c13 = _INVERSE_FACTORIALS
    for j in range(n):
        a = max(x[j], _EXP_FLOOR)
        k = math.floor(a * _LOG2_E + 0.5)
        r = (a - k * _LN2_HIGH) - k * _LN2_LOW
        p = c12 + r * c13
        p = c11 + r * p
        p = c10 + r * p
        p = c9 + r * p
        p = c8 + r * p
        p = c7 + r * p
        p = c6 + r * p
        p = c5 + r * p
        p = c4 + r * p
        p = c3 + r * p
        p = c2 + r * p
        x[j] = 1.0 + r * (1.0 + r * p)
        bits[j] = (np.int64(k) + 1023) << 52
    scale = bits.view(np.float64)
    for j in range(n):
        x[j] *= scale[j]
