"""MitsubaRenderer: the drprep Scene rendered by Mitsuba matches the fixture's own renders."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from drprep_torch import load_scene
from drprep_torch.imageio import read_exr

from .conftest import ROOT

DIRECT = ROOT / "configs" / "cornell_box_direct.yaml"


@pytest.fixture(scope="module")
def direct_scene():
    return load_scene(DIRECT)


@pytest.fixture(scope="module")
def reflectances(direct_scene):
    materials = json.loads((ROOT / "data" / "cornell_box_direct" / "materials.json").read_text())
    return torch.tensor([materials["objects"][n]["reflectance"] for n in direct_scene.object_names])


def test_mitsuba_albedos_reproduce_the_fixture_references(mi, direct_scene, reflectances):
    from drprep_torch.training.mitsuba_render import MitsubaRenderer

    images = MitsubaRenderer(direct_scene, spp=32).render(reflectances)
    for camera, image in zip(direct_scene.cameras, images, strict=True):
        reference = read_exr(camera.reference)
        assert image.shape == reference.shape
        np.testing.assert_allclose(
            image.numpy().mean(axis=(0, 1)), reference.mean(axis=(0, 1)), rtol=5e-3
        )
        # Per pixel only the render's own noise remains: a 32 spp render against 1024 spp.
        blurred = np.abs(image.numpy() - reference).mean() / reference.mean()
        assert blurred < 0.05, camera.name


def test_an_object_albedo_changes_only_that_object(mi, direct_scene, reflectances):
    import kornia

    from drprep_torch.tracing.raytracing import RayTracer
    from drprep_torch.training.mitsuba_render import MitsubaRenderer

    renderer = MitsubaRenderer(direct_scene, spp=8, seed=5)
    red = direct_scene.object_names.index("red_wall")
    dark = reflectances.clone()
    dark[red] = 0.0
    base, changed = renderer.render(reflectances)[0], renderer.render(dark)[0]
    camera = direct_scene.cameras[0]
    with RayTracer(direct_scene) as tracer:
        origins, directions = camera.rays(camera.pixel_centers())
        hit = tracer.intersect(origins, directions).object_id.reshape(camera.height, camera.width)
    on_red = torch.from_numpy(hit == red).float()[None, None]
    inside = kornia.morphology.erosion(on_red, torch.ones(3, 3))[0, 0].bool()  # whole footprint
    elsewhere = ~kornia.morphology.dilation(on_red, torch.ones(3, 3))[0, 0].bool()
    assert inside.sum() > 1000
    assert float(base[inside].mean()) > 0.01
    # Direct light only: a black red wall is black, and nothing else changes but noise.
    assert float(changed[inside].abs().max()) == 0.0
    np.testing.assert_allclose(
        changed[elsewhere].mean(0).numpy(), base[elsewhere].mean(0).numpy(), rtol=0.02
    )


def test_albedo_shape_is_checked(mi, direct_scene):
    from drprep_torch.training.mitsuba_render import MitsubaRenderer

    with pytest.raises(ValueError, match="albedo"):
        MitsubaRenderer(direct_scene, spp=1).render(torch.ones(2, 3))
