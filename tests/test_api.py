"""The public names a user imports: removing one is a breaking change, so it is pinned."""

import os
import subprocess
import sys

import torch

import drprep_torch

PUBLIC = {
    "AreaLight",
    "Camera",
    "CameraView",
    "DRPointBatchSampler",
    "DRPointDataset",
    "DRPoints",
    "Denoise",
    "DenoiseConfig",
    "DetectMixedPixels",
    "DetectNoise",
    "DirectionalLight",
    "FormPoints",
    "FormationConfig",
    "InputError",
    "LightSamplingConfig",
    "MitsubaRays",
    "MitsubaRenderer",
    "MixedPixelConfig",
    "MixedReconstructionConfig",
    "NeighbourhoodConfig",
    "NoiseConfig",
    "PointLight",
    "PreprocessConfig",
    "RayTracer",
    "ReconstructMixed",
    "ReselectOnPlateau",
    "Reselection",
    "SampleWeights",
    "Scene",
    "SceneObject",
    "Select",
    "SelectionConfig",
    "TracingConfig",
    "TriangleMesh",
    "ViewDetail",
    "ViewDetailConfig",
    "__version__",
    "batch_loader",
    "denoise",
    "denoised_images",
    "detect_mixed",
    "detect_noise",
    "form_points",
    "load_scene",
    "preprocess",
    "region_statistics",
    "run_preprocess",
    "select",
    "view_detail",
}


def test_public_api_is_pinned():
    assert set(drprep_torch.__all__) == PUBLIC
    for name in PUBLIC:
        assert hasattr(drprep_torch, name), name


def test_input_error_is_a_value_error_naming_file_and_field():
    error = drprep_torch.InputError("scene.yaml", "lights", "no lights")
    assert isinstance(error, ValueError)
    assert str(error) == "scene.yaml: lights: no lights"


def test_the_stages_composed_by_hand_give_what_preprocess_gives(cornell_scene, cornell_points):
    scene = cornell_scene
    points = drprep_torch.FormPoints(progress=False)(scene)
    for stage in (
        drprep_torch.DetectMixedPixels(),
        drprep_torch.DetectNoise(scene=scene),
        drprep_torch.Denoise(scene=scene),
        drprep_torch.ViewDetail(),
        drprep_torch.ReconstructMixed(scene=scene),
    ):
        points = stage(points)
    assert torch.equal(points.obs_denoised, cornell_points.obs_denoised)


def test_the_first_run_says_it_compiles_the_kernels(cornell_scene, monkeypatch, capsys):
    from drprep_torch import pipeline

    monkeypatch.setattr(pipeline, "uncompiled_kernels", lambda: ["neighbour_kernels.fit"])
    config = drprep_torch.PreprocessConfig(multi_view=False)
    drprep_torch.preprocess(cornell_scene, config, progress=True)
    assert "compiling 1 kernels with numba; this happens once" in capsys.readouterr().err
    drprep_torch.preprocess(cornell_scene, config, progress=False)
    assert capsys.readouterr().err == ""


def test_an_empty_numba_cache_lists_every_kernel(tmp_path):
    probe = (
        "from drprep_torch.stages.kernel_cache import uncompiled_kernels\n"
        "print(' '.join(uncompiled_kernels()))\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, env=env, check=True
    )
    names = out.stdout.split()
    assert "neighbour_kernels.irradiance_fit_kernel" in names
    assert "formation_kernels.free_pixels_kernel" in names
    assert "camera_order._counting_order_kernel" in names  # the write stage's
    assert "compiled.exp_in_place" in names  # only ever called from other kernels
    # Each kernel once, under the module that defines it (not where it is imported).
    assert "projection.pixel_footprint" in names
    assert [n for n in names if n.endswith(".pixel_footprint")] == ["projection.pixel_footprint"]


def test_every_ray_tracer_runs_on_the_configured_threads(cornell_scene, monkeypatch):
    from drprep_torch.tracing import raytracing

    threads = []
    make = raytracing.RayTracer.__init__

    def recording(self, scene, config=None):
        make(self, scene, config)
        threads.append(self.threads)

    monkeypatch.setattr(raytracing.RayTracer, "__init__", recording)
    config = drprep_torch.PreprocessConfig(tracing=drprep_torch.TracingConfig(threads=1))
    drprep_torch.preprocess(cornell_scene, config, progress=False)
    assert len(threads) >= 2  # formation, and the mixed pixels' sub-pixel rays
    assert set(threads) == {1}
