"""How rays are traced and direct light is sampled: the tracing stage's configuration.

Plain data with its checks, kept apart from the engine (Embree, numpy's kernels, torch) so
that the command line can show and check these values without loading any of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import is_count, is_real, require

#: Rays per Embree call: bounds the memory of every query at any image size.
DEFAULT_CHUNK_RAYS = 1 << 18


@dataclass(frozen=True)
class TracingConfig:
    """How every stage that traces rays runs its queries (one :class:`RayTracer` each).

    Attributes:
        chunk_rays: rays per Embree call; bounds memory at any image size.
        threads: ray-tracing threads (default: all cores).
    """

    chunk_rays: int = DEFAULT_CHUNK_RAYS
    threads: int | None = None

    def __post_init__(self) -> None:
        chunk, threads = self.chunk_rays, self.threads
        require(is_count(chunk) and chunk >= 1, "chunk_rays", "an integer >= 1", chunk)
        ok = threads is None or (is_count(threads) and threads >= 1)
        require(ok, "threads", "None or an integer >= 1", threads)


@dataclass(frozen=True)
class LightSamplingConfig:
    """How direct light is estimated.

    Attributes:
        area_samples: shadow rays per area light and point, a perfect square (a ``k x k``
            grid of strata over the light's area, shifted at random per point). They decide
            visibility and shadowing only (unshadowed irradiance is exact).
        penumbra_samples: area samples for points on a shadow boundary (unlit, next to a lit
            pixel), which point formation samples again: a sliver of visible light is what a
            few samples miss. A perfect square; 0 turns the second pass off.
        penumbra_outline_samples: samples along the light's outline in that second pass; a
            sliver of visible light always touches the outline (unless a gap between two
            occluders lets it through the middle).
        partial_samples: area samples for points that the passes above find partly
            shadowed by an area light (a perfect square; 0 keeps their estimate), taken where
            they find light. Their irradiance is the denoiser's regressor, and 64 samples take
            its error in a penumbra from ~6 % to ~2 %.
        faint_samples: area samples for the points that the passes above find seeing less
            than ``faint_visibility`` of a light (a perfect square; 0 keeps their estimate).
            An error of 2 % of the light is a third of the irradiance where a point sees 6 %
            of it, and a neighbourhood's line fit reads the point there. A point that a finer
            pass finds unlit stays lit, at no more than ``1 / (samples + 2)`` of the light.
        faint_visibility: the share of a light below which a partly shadowed point is faint.
        cos_min: the paper's grazing cut-off: a light direction counts only where
            ``cos(normal, light) > cos_min`` (0.01 in the paper).
        seed: seed of the jitter, so two runs give the same bits.
    """

    area_samples: int = 16
    penumbra_samples: int = 16
    penumbra_outline_samples: int = 32
    partial_samples: int = 64
    faint_samples: int = 256
    faint_visibility: float = 0.5
    cos_min: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        for name, least in (
            ("area_samples", 1),
            ("penumbra_samples", 0),
            ("partial_samples", 0),
            ("faint_samples", 0),
        ):
            value = getattr(self, name)
            square = is_count(value) and value >= least and math.isqrt(value) ** 2 == value
            require(square, name, f"a perfect square >= {least}", value)
        outline = self.penumbra_outline_samples
        require(is_count(outline) and outline >= 0, "penumbra_outline_samples", ">= 0", outline)
        faint = self.faint_visibility
        require(is_real(faint) and 0.0 < faint <= 1.0, "faint_visibility", "in (0, 1]", faint)
        require(-1.0 <= self.cos_min < 1.0, "cos_min", "in [-1, 1)", self.cos_min)
        require(is_count(self.seed) and self.seed >= 0, "seed", "an integer >= 0", self.seed)
