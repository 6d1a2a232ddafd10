"""Named floors and tolerances that keep divisions, logarithms and solves finite.

Radiance, irradiance and weights are unbounded HDR values; these floors sit far below any
value a capture holds, so they change no result that is defined and only keep an undefined
one (0 / 0, log 0) finite, where the caller then decides what it means.
"""

from __future__ import annotations

#: Floor of a positive float32-range quantity before it divides or is logged (radiance,
#: irradiance, luminance, a sum of weights): below every normal float32 value a capture holds
#: (the smallest normal float32 is 1.2e-38, the dimmest pixels ~1e-10).
TINY = 1e-30

#: Floor of a float64 sum (squared differences, products of weights) that may underflow
#: float32's range yet must still divide.
TINY_F64 = 1e-300

#: Below this |cos| (or |determinant|), a ray runs along a plane: no intersection is taken.
PARALLEL = 1e-12

#: Added to the diagonal of a small normal-equation matrix so a degenerate window (every
#: pixel on one line) still solves; far below the counts and moments it is added to.
SOLVE_JITTER = 1e-9
