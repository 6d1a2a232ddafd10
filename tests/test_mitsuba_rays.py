"""MitsubaRays: Mitsuba's radiance along Dataset rays, its gradients, and fits to the truth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from drprep_torch import DRPointDataset, load_scene, preprocess
from drprep_torch.training.mitsuba_rays import MitsubaRays, worst_relative_error

from .conftest import ROOT

XML = ROOT / "data" / "cornell_box_direct" / "scene.xml"
IMAGES = str(ROOT / "data" / "cornell_box_direct" / "images" / "{name}.exr")


@pytest.fixture(scope="module")
def direct_points(mi):
    return preprocess(load_scene(XML, IMAGES), progress=False)


def test_parameters_are_the_scenes_reflectances(mi):
    model = MitsubaRays(XML)
    assert model.keys[0] == "floor.bsdf.reflectance.value" and len(model.keys) == 7
    assert not any(key.startswith("ceiling_light") for key in model.keys)
    red = model.named_values()["red_wall.bsdf.reflectance.value"]
    torch.testing.assert_close(red, torch.tensor([0.570068, 0.0430135, 0.0443706]))


def test_radiance_along_the_observed_rays_matches_the_denoised_targets(mi, direct_points):
    ds = DRPointDataset(direct_points, fraction=0.1)
    batch = ds[torch.arange(len(ds))]
    model = MitsubaRays(XML, spp=16)
    radiance = model(batch["origin"], batch["direction"]).detach()
    clean = batch["weight"] == 1
    # Per object, the mean radiance Mitsuba computes along the rays is the mean target.
    for obj in torch.unique(batch["object"]):
        mine = clean & (batch["object"] == obj)
        torch.testing.assert_close(
            radiance[mine].mean(0), batch["radiance"][mine].mean(0), rtol=0.02, atol=1e-3
        )


def test_gradients_are_those_of_a_radiance_linear_in_the_reflectance(mi, direct_points):
    """Under direct light a diffuse surface's radiance is ``rho * E / pi``: the gradient of the
    summed radiance with respect to ``rho`` is that sum over ``rho``."""
    ds = DRPointDataset(direct_points, fraction=0.1)
    batch = ds[torch.arange(len(ds))]
    model = MitsubaRays(XML, spp=16)
    radiance = model(batch["origin"], batch["direction"])
    radiance.sum(dim=0).dot(torch.ones(3)).backward()
    floor = model.keys.index("floor.bsdf.reflectance.value")
    mine = batch["object"] == direct_points.object_names.index("floor")
    expected = radiance.detach()[mine].sum(0) / model.values[floor].detach()
    torch.testing.assert_close(model.values[floor].grad, expected, rtol=0.02, atol=0.0)


def test_a_short_fit_on_the_selected_rays_recovers_the_reflectances(mi, direct_points):
    ds = DRPointDataset(direct_points, fraction=0.01)
    model = MitsubaRays(XML, spp=4)
    lit = {direct_points.object_names[i] for i in direct_points.object_id.unique().tolist()}
    truth = {k: v for k, v in model.named_values().items() if k.split(".")[0] in lit}
    for value in model.values:
        value.data.fill_(0.5)
    errors = []
    model.fit(ds, 300, lr=0.02, callback=lambda i, v: errors.append(worst_relative_error(v, truth)))
    assert errors[0] > 0.3 and min(errors[-20:]) < 0.02, errors[-20:]


def test_renders_every_sensor_as_the_scene_images(mi):
    model = MitsubaRays(XML, render_spp=16)
    scene = load_scene(XML, IMAGES)
    renders = model.render()
    assert [tuple(r.shape) for r in renders] == [(c.height, c.width, 3) for c in scene.cameras]
    for render, image in zip(renders, scene.images, strict=True):
        np.testing.assert_allclose(render.mean().item(), image.mean(), rtol=0.02)


def test_shapes_that_share_a_bsdf_share_one_parameter(mi, tmp_path):
    (tmp_path / "scene.xml").write_text(
        """<scene version="3.0.0">
        <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.8, 0.7, 0.6"/></bsdf>
        <shape type="rectangle" id="a"><ref id="white"/></shape>
        <shape type="rectangle" id="b"><ref id="white"/></shape>
        <shape type="rectangle" id="panel">
          <emitter type="area"><rgb name="radiance" value="1, 1, 1"/></emitter>
        </shape>
        <sensor type="perspective" id="cam"><film type="hdrfilm"/></sensor>
        </scene>"""
    )
    model = MitsubaRays(tmp_path / "scene.xml")
    assert model.keys == ["white.reflectance.value"]
    torch.testing.assert_close(model.values[0].detach(), torch.tensor([0.8, 0.7, 0.6]))


CBOX = ROOT / "data" / "mitsuba_cbox" / "cbox.xml"


def test_default_keys_leave_out_the_bsdfs_only_emitting_shapes_use(mi):
    """The luminaire of Mitsuba's Cornell box has a BSDF of its own (``light``) and takes its
    emitter by ``<ref>``: nothing in the images constrains that reflectance."""
    model = MitsubaRays(CBOX, defines={"res": 96})
    assert model.keys == [
        "white.reflectance.value",
        "green.reflectance.value",
        "red.reflectance.value",
        "box.reflectance.value",
    ]
    assert "light.reflectance.value" in model.params  # there, but not fitted


def test_unnamed_shapes_give_stable_keys_after_their_mesh_file(mi, tmp_path):
    (tmp_path / "quad.obj").write_text("v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nf 1 2 3\nf 1 3 4\n")
    (tmp_path / "scene.xml").write_text(
        """<scene version="3.0.0">
        <shape type="obj"><string name="filename" value="quad.obj"/>
          <bsdf type="twosided"><bsdf type="diffuse">
            <rgb name="reflectance" value="0.2, 0.4, 0.6"/></bsdf></bsdf></shape>
        <shape type="rectangle">
          <transform name="to_world"><translate z="2"/></transform>
          <emitter type="area"><rgb name="radiance" value="1, 1, 1"/></emitter>
        </shape>
        <sensor type="perspective"><film type="hdrfilm"/></sensor>
        </scene>"""
    )
    model = MitsubaRays(tmp_path / "scene.xml")
    assert model.keys == ["quad.bsdf.brdf_0.reflectance.value"]
    torch.testing.assert_close(model.values[0].detach(), torch.tensor([0.2, 0.4, 0.6]))


def test_a_drprep_scene_gives_every_object_its_reflectance(mi):
    scene = load_scene(ROOT / "configs" / "cornell_box_direct.yaml")
    model = MitsubaRays(scene)
    expected = {f"{name}.bsdf.reflectance.value" for name in scene.object_names}
    assert set(model.keys) == expected and len(model.keys) == len(expected)


def test_an_integrator_without_a_reverse_mode_derivative_is_refused_in_one_line(mi):
    with pytest.raises(ValueError) as error:
        MitsubaRays(XML, integrator={"type": "path", "max_depth": 8})
    message = str(error.value)
    assert "\n" not in message and "'path'" in message
    for name in ("direct", "prb", "prb_basic", "prb_projective", "direct_projective"):
        assert f" {name}," in message or message.endswith(f" {name}")


GI_XML = ROOT / "data" / "cornell_box" / "scene.xml"
GI_IMAGES = str(ROOT / "data" / "cornell_box" / "images" / "{name}.exr")


@pytest.fixture(scope="module")
def path_traced_points(mi):
    """The path-traced Cornell box (8 spp, indirect light in every pixel), preprocessed."""
    return preprocess(load_scene(GI_XML, GI_IMAGES), progress=False)


def _summed_radiance(model, batch, seed: int) -> torch.Tensor:
    model.seed = seed  # the same samples for both sides of a finite difference
    return model(batch["origin"], batch["direction"]).detach().double().sum(0)


@pytest.mark.parametrize(
    ("integrator", "spp"),
    # prb_basic samples the light only by BSDF sampling: the noisiest, given the most samples.
    [("prb", 8), ("prb_basic", 64), ("prb_projective", 8), ("direct_projective", 8)],
)
def test_a_differentiable_integrators_ray_gradients_are_the_derivative_of_its_radiance(
    mi, path_traced_points, integrator, spp
):
    """The adjoint pass on the Dataset's rays gives the derivative of the summed radiance
    with respect to a reflectance: the central difference of the primal pass (common random
    numbers) agrees. Under global illumination the floor's reflectance also lights every
    other object, and the radiance is not linear in it."""
    ds = DRPointDataset(path_traced_points, fraction=0.1)
    batch = ds[torch.arange(len(ds))]
    settings = {"type": integrator}
    if integrator != "direct_projective":
        settings["max_depth"] = 6
    model = MitsubaRays(GI_XML, spp=spp, integrator=settings)
    floor = model.keys.index("floor.bsdf.reflectance.value")
    base = model.values[floor].detach().clone()
    model.seed = 1000
    model(batch["origin"], batch["direction"]).sum().backward()
    gradient = model.values[floor].grad.double()
    step = 0.05
    difference = torch.zeros(3, dtype=torch.float64)
    for channel in range(3):
        for sign in (1.0, -1.0):
            model.values[floor].data.copy_(base)
            model.values[floor].data[channel] += sign * step
            difference[channel] += sign * _summed_radiance(model, batch, 7).sum()
    difference /= 2 * step
    model.values[floor].data.copy_(base)
    assert (gradient > 0).all()
    torch.testing.assert_close(gradient, difference, rtol=0.04, atol=0.0)


def test_points_hashed_over_exact_bytes_are_of_the_same_scene(mi, direct_points):
    """Points files of earlier versions hold the geometry hash over the reals' exact bytes;
    the renderer accepts it beside the rounded one, and nothing else."""
    scene = load_scene(XML, IMAGES)
    rounded, exact = scene.geometry_hashes
    assert rounded == direct_points.geometry_hash and exact != rounded
    model = MitsubaRays(XML)
    model.check_dataset(DRPointDataset(direct_points.replace(geometry_hash=exact), 0.1))
    with pytest.raises(ValueError, match="another scene"):
        model.check_dataset(DRPointDataset(direct_points.replace(geometry_hash="0" * 64), 0.1))
