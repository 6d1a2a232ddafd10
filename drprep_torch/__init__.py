"""drprep_torch: image preprocessing for differentiable rendering.

Turns a triangle-mesh scene, its lights, its cameras and their HDR images into DRPoints:
direct-lit surface points seen from many cameras, with their observations, and serves them to
a training loop. The subpackages follow the pipeline: ``importers`` (scene files), ``tracing``
(Embree queries and direct light), ``stages`` (the transforms on DRPoints), ``training`` (the
Dataset, reselection, Mitsuba). See DESIGN.md for the stages and README.md for the method.
"""

from typing import TYPE_CHECKING

__version__ = "0.1.0"

#: Where each public name lives. They are imported on first use (PEP 562), so that
#: ``import drprep_torch`` and the command line's ``--help`` do not load torch, numba and
#: Embree until something needs them.
_EXPORTS = {
    "AreaLight": ".scene",
    "batch_loader": ".training.sampling",
    "Camera": ".cameras",
    "CameraView": ".points",
    "Denoise": ".stages.denoising",
    "denoise": ".stages.denoising",
    "DenoiseConfig": ".stages.denoising",
    "denoised_images": ".stages.denoising",
    "detect_mixed": ".stages.mixed_pixels",
    "detect_noise": ".stages.noise",
    "DetectMixedPixels": ".stages.mixed_pixels",
    "DetectNoise": ".stages.noise",
    "DirectionalLight": ".scene",
    "DRPointBatchSampler": ".training.sampling",
    "DRPointDataset": ".training.dataset",
    "DRPoints": ".points",
    "form_points": ".stages.formation",
    "FormationConfig": ".stages.formation",
    "FormPoints": ".stages.formation",
    "InputError": ".errors",
    "LightSamplingConfig": ".tracing.config",
    "load_scene": ".importers.yaml_scene",
    "MitsubaRays": ".training.mitsuba_rays",
    "MitsubaRenderer": ".training.mitsuba_render",
    "MixedPixelConfig": ".stages.mixed_pixels",
    "MixedReconstructionConfig": ".stages.mixed_reconstruction",
    "NeighbourhoodConfig": ".stages.neighbourhoods",
    "NoiseConfig": ".stages.noise",
    "PointLight": ".scene",
    "preprocess": ".pipeline",
    "PreprocessConfig": ".pipeline",
    "RayTracer": ".tracing.raytracing",
    "ReconstructMixed": ".stages.mixed_reconstruction",
    "region_statistics": ".region_stats",
    "run_preprocess": ".run",
    "Reselection": ".training.reselection",
    "ReselectOnPlateau": ".training.reselection",
    "SampleWeights": ".training.dataset",
    "Scene": ".scene",
    "SceneObject": ".scene",
    "Select": ".stages.selection",
    "select": ".stages.selection",
    "SelectionConfig": ".stages.selection",
    "TracingConfig": ".tracing.config",
    "TriangleMesh": ".scene",
    "view_detail": ".stages.view_detail",
    "ViewDetail": ".stages.view_detail",
    "ViewDetailConfig": ".stages.view_detail",
}

__all__ = [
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
]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # what static analysis and IDEs read
    from .cameras import Camera
    from .errors import InputError
    from .importers.yaml_scene import load_scene
    from .pipeline import PreprocessConfig, preprocess
    from .points import CameraView, DRPoints
    from .region_stats import region_statistics
    from .run import run_preprocess
    from .scene import AreaLight, DirectionalLight, PointLight, Scene, SceneObject, TriangleMesh
    from .stages.denoising import Denoise, DenoiseConfig, denoise, denoised_images
    from .stages.formation import FormationConfig, FormPoints, form_points
    from .stages.mixed_pixels import DetectMixedPixels, MixedPixelConfig, detect_mixed
    from .stages.mixed_reconstruction import MixedReconstructionConfig, ReconstructMixed
    from .stages.neighbourhoods import NeighbourhoodConfig
    from .stages.noise import DetectNoise, NoiseConfig, detect_noise
    from .stages.selection import Select, SelectionConfig, select
    from .stages.view_detail import ViewDetail, ViewDetailConfig, view_detail
    from .tracing.config import LightSamplingConfig, TracingConfig
    from .tracing.raytracing import RayTracer
    from .training.dataset import DRPointDataset, SampleWeights
    from .training.mitsuba_rays import MitsubaRays
    from .training.mitsuba_render import MitsubaRenderer
    from .training.reselection import Reselection, ReselectOnPlateau
    from .training.sampling import DRPointBatchSampler, batch_loader
