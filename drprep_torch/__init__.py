"""drprep_torch: image preprocessing for differentiable rendering.

Turns a triangle-mesh scene, its lights, its cameras and their HDR images into DRPoints:
direct-lit surface points seen from many cameras, with their observations. See DESIGN.md for
the stages and SPEC.md for the method.
"""

from .cameras import Camera
from .errors import InputError
from .formation import FormationConfig, FormPoints, form_points
from .lighting import LightSamplingConfig
from .pipeline import PreprocessConfig, preprocess
from .points import CameraView, DRPoints
from .raytracing import RayTracer
from .scene import AreaLight, PointLight, Scene, SceneObject, TriangleMesh
from .scene_yaml import load_scene

__version__ = "0.1.0"

__all__ = [
    "AreaLight",
    "Camera",
    "CameraView",
    "DRPoints",
    "FormPoints",
    "FormationConfig",
    "InputError",
    "LightSamplingConfig",
    "PointLight",
    "PreprocessConfig",
    "RayTracer",
    "Scene",
    "SceneObject",
    "TriangleMesh",
    "__version__",
    "form_points",
    "load_scene",
    "preprocess",
]
