"""Shared fixtures: the shipped Cornell box, still life, textured scene and glossy sphere, a
seeded RNG and Mitsuba (llvm variant)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import drprep_torch

ROOT = Path(__file__).resolve().parents[1]
CORNELL_BOX = ROOT / "configs" / "cornell_box.yaml"
STILL_LIFE = ROOT / "configs" / "still_life.yaml"
TEXTURED = ROOT / "configs" / "textured.yaml"
GLOSSY_SPHERE = ROOT / "configs" / "glossy_sphere.yaml"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def cornell_scene() -> drprep_torch.Scene:
    return drprep_torch.load_scene(CORNELL_BOX)


@pytest.fixture(scope="session")
def cornell_points(cornell_scene) -> drprep_torch.DRPoints:
    return drprep_torch.preprocess(cornell_scene, progress=False)


@pytest.fixture(scope="session")
def still_life_scene() -> drprep_torch.Scene:
    return drprep_torch.load_scene(STILL_LIFE)


@pytest.fixture(scope="session")
def still_life_points(still_life_scene) -> drprep_torch.DRPoints:
    return drprep_torch.preprocess(still_life_scene, progress=False)


@pytest.fixture(scope="session")
def textured_scene() -> drprep_torch.Scene:
    return drprep_torch.load_scene(TEXTURED)


@pytest.fixture(scope="session")
def textured_points(textured_scene) -> drprep_torch.DRPoints:
    return drprep_torch.preprocess(textured_scene, progress=False)


@pytest.fixture(scope="session")
def glossy_scene() -> drprep_torch.Scene:
    return drprep_torch.load_scene(GLOSSY_SPHERE)


@pytest.fixture(scope="session")
def glossy_points(glossy_scene) -> drprep_torch.DRPoints:
    return drprep_torch.preprocess(glossy_scene, progress=False)


@pytest.fixture(scope="session")
def mi():
    """Mitsuba 3 with the vectorised ``llvm_ad_rgb`` variant.

    Skipped where Mitsuba is not installed; under CI (``CI=true``) a missing Mitsuba or
    libLLVM fails instead, so the external-truth tests cannot vanish silently.
    """
    from drprep_torch.mitsuba_loader import import_mitsuba

    try:
        mitsuba = import_mitsuba("llvm_ad_rgb")
    except Exception as exc:  # ImportError, or drjit failing to load libLLVM
        if os.environ.get("CI"):
            pytest.fail(f"Mitsuba llvm_ad_rgb is required in CI: {exc}")
        pytest.skip(f"Mitsuba llvm_ad_rgb unavailable: {exc}")
    return mitsuba
