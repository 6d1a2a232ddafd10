"""drprep_torch: image preprocessing for differentiable rendering.

Turns a triangle-mesh scene, its lights, its cameras and their HDR images into DRPoints:
direct-lit surface points seen from many cameras, with their observations. See DESIGN.md for
the stages and README.md for the method.
"""

from .cameras import Camera
from .dataset import DRPointDataset, SampleWeights
from .denoising import Denoise, DenoiseConfig, denoise, denoised_images
from .errors import InputError
from .formation import FormationConfig, FormPoints, form_points
from .lighting import LightSamplingConfig
from .mixed_pixels import DetectMixedPixels, MixedPixelConfig, detect_mixed
from .neighbourhoods import NeighbourhoodConfig
from .noise import DetectNoise, NoiseConfig, detect_noise
from .pipeline import PreprocessConfig, preprocess
from .points import CameraView, DRPoints
from .raytracing import RayTracer
from .region_stats import region_statistics
from .reselection import Reselection, ReselectOnPlateau
from .sampling import DRPointBatchSampler, batch_loader
from .scene import AreaLight, PointLight, Scene, SceneObject, TriangleMesh
from .scene_yaml import load_scene
from .selection import Select, SelectionConfig, select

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
    "FormPoints",
    "FormationConfig",
    "InputError",
    "LightSamplingConfig",
    "MixedPixelConfig",
    "NeighbourhoodConfig",
    "NoiseConfig",
    "PointLight",
    "PreprocessConfig",
    "RayTracer",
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
