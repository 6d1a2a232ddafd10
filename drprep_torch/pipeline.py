"""``preprocess``: the stages in order, from a Scene to DRPoints.

Each stage is a callable transform (a config dataclass plus ``__call__``), in the spirit of
torchvision's transforms; this module only chains them. Today the chain is point formation;
the noise, denoising and selection stages append to it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .formation import FormationConfig, FormPoints
from .points import DRPoints
from .scene import Scene


@dataclass(frozen=True)
class PreprocessConfig:
    """Configuration of every stage, each with the paper's defaults.

    Attributes:
        formation: point formation (light samples, cosine cut-off, chunking, seed).
    """

    formation: FormationConfig = field(default_factory=FormationConfig)


def preprocess(
    scene: Scene, config: PreprocessConfig | None = None, progress: bool | None = None
) -> DRPoints:
    """Run the preprocessing stages on a scene.

    Args:
        scene: from :func:`drprep_torch.load_scene`.
        config: stage parameters (defaults: the paper's).
        progress: show progress bars (``None``: only on a terminal).

    Returns:
        The scene's DRPoints.
    """
    config = config or PreprocessConfig()
    return FormPoints(config.formation, progress=progress)(scene)
