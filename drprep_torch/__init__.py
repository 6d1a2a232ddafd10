"""drprep_torch: image preprocessing for differentiable rendering.

Turns a triangle-mesh scene, its lights, its cameras and their HDR images into DRPoints:
direct-lit surface points seen from many cameras, with their observations, and serves them to
a training loop. The subpackages follow the pipeline: ``importers`` (scene files), ``tracing``
(Embree queries and direct light), ``stages`` (the transforms on DRPoints), ``training`` (the
Dataset, reselection, Mitsuba). See DESIGN.md for the stages and README.md for the method.
"""

from .cameras import Camera
from .errors import InputError
from .importers.yaml_scene import load_scene
from .pipeline import PreprocessConfig, preprocess
from .points import CameraView, DRPoints
from .region_stats import region_statistics
from .scene import AreaLight, DirectionalLight, PointLight, Scene, SceneObject, TriangleMesh
from .stages.denoising import Denoise, DenoiseConfig, denoise, denoised_images
from .stages.formation import FormationConfig, FormPoints, form_points
from .stages.mixed_pixels import DetectMixedPixels, MixedPixelConfig, detect_mixed
from .stages.mixed_reconstruction import ReconstructMixed
from .stages.neighbourhoods import NeighbourhoodConfig
from .stages.noise import DetectNoise, NoiseConfig, detect_noise
from .stages.selection import Select, SelectionConfig, select
from .tracing.lighting import LightSamplingConfig
from .tracing.raytracing import RayTracer
from .training.dataset import DRPointDataset, SampleWeights
from .training.mitsuba_rays import MitsubaRays
from .training.mitsuba_render import MitsubaRenderer
from .training.reselection import Reselection, ReselectOnPlateau
from .training.sampling import DRPointBatchSampler, batch_loader

__version__ = "0.1.0"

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
    "TriangleMesh",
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
    "select",
]
