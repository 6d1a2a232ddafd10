"""Shared fixtures: the shipped Cornell box, still life, textured scenes and glossy sphere, a
seeded RNG, Mitsuba (llvm variant) and a small tmpfs to fill."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import drprep_torch

ROOT = Path(__file__).resolve().parents[1]
CORNELL_BOX = ROOT / "configs" / "cornell_box.yaml"
STILL_LIFE = ROOT / "configs" / "still_life.yaml"
TEXTURED = ROOT / "configs" / "textured.yaml"
GLOSSY_SPHERE = ROOT / "configs" / "glossy_sphere.yaml"
TILES = ROOT / "configs" / "tiles.yaml"
MITSUBA_CBOX = ROOT / "data" / "mitsuba_cbox"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture
def tmpfs(tmp_path, request):
    """A tmpfs of ``request.param`` (512k if not parametrised) mounted at ``tmp_path /
    "volume"`` (as root, where mounting is allowed)."""
    volume = tmp_path / "volume"
    volume.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a file system needs root")
    size = getattr(request, "param", "512k")
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(volume)])
    if mounted.returncode:
        pytest.skip("this machine does not allow mounting a tmpfs")
    yield volume
    # Lazily: a failed test may still hold a file or a mapping there.
    subprocess.run(["umount", "--lazy", str(volume)], check=True)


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
def tiles() -> tuple[drprep_torch.Scene, drprep_torch.DRPoints]:
    """``data/tiles``, made after the per-view stage's first thresholds were set."""
    scene = drprep_torch.load_scene(TILES)
    return scene, drprep_torch.preprocess(scene, progress=False)


def _with_oidn_prior(scene: drprep_torch.Scene) -> drprep_torch.DRPoints:
    """Preprocessed with Open Image Denoise's prior on textured objects, as
    ``drprep preprocess --oidn-prior`` does."""
    from drprep_torch.stages.view_detail import OIDN_PRIOR_WEIGHT

    detail = drprep_torch.ViewDetailConfig(oidn_weight=OIDN_PRIOR_WEIGHT)
    config = drprep_torch.PreprocessConfig(view_detail=detail)
    return drprep_torch.preprocess(scene, config, progress=False)


@pytest.fixture(scope="session")
def textured_points_with_oidn_prior(textured_scene) -> drprep_torch.DRPoints:
    return _with_oidn_prior(textured_scene)


@pytest.fixture(scope="session")
def tiles_with_oidn_prior(tiles) -> tuple[drprep_torch.Scene, drprep_torch.DRPoints]:
    return tiles[0], _with_oidn_prior(tiles[0])


@pytest.fixture(scope="session")
def glossy_scene() -> drprep_torch.Scene:
    return drprep_torch.load_scene(GLOSSY_SPHERE)


@pytest.fixture(scope="session")
def glossy_points(glossy_scene) -> drprep_torch.DRPoints:
    return drprep_torch.preprocess(glossy_scene, progress=False)


@pytest.fixture(scope="session")
def mitsuba_cbox_scene(mi) -> drprep_torch.Scene:
    """Mitsuba's Cornell box as its authors write it (``data/mitsuba_cbox``), at 96^2."""
    return drprep_torch.load_scene(
        MITSUBA_CBOX / "cbox.xml",
        images=str(MITSUBA_CBOX / "images" / "{name}.exr"),
        references=str(MITSUBA_CBOX / "reference" / "{name}.exr"),
        defines={"res": 96},
    )


@pytest.fixture(scope="session")
def mitsuba_cbox_points(mitsuba_cbox_scene) -> drprep_torch.DRPoints:
    return drprep_torch.preprocess(mitsuba_cbox_scene, progress=False)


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


#: The textured quad's texture: this many texels a side.
TEXTURED_QUAD_TEXELS = 16

TEXTURED_QUAD = """<scene version="3.0.0">
  <integrator type="direct"/>
  <shape type="obj" id="floor">
    <string name="filename" value="floor.obj"/>
    <bsdf type="diffuse">
      <texture type="bitmap" name="reflectance">
        <string name="filename" value="texture.exr"/>
        <string name="format" value="variant"/>
        <string name="wrap_mode" value="clamp"/>
      </texture>
    </bsdf>
  </shape>
  <shape type="rectangle" id="light">
    <transform name="to_world">
      <rotate x="1" angle="90"/><scale value="0.6"/><translate y="2"/>
    </transform>
    <emitter type="area"><rgb name="radiance" value="12, 12, 12"/></emitter>
  </shape>
  {sensors}
</scene>
"""

TEXTURED_QUAD_SENSOR = """<sensor type="perspective" id="cam{k}">
    <float name="fov" value="45"/>
    <transform name="to_world">
      <lookat origin="{x}, 2.6, {z}" target="0, 0, 0" up="0, 1, 0"/>
    </transform>
    <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="64"/>
      <rfilter type="box"/></film>
    <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
  </sensor>"""


@pytest.fixture(scope="session")
def textured_quad(mi, tmp_path_factory):
    """A floor with a 16x16 texture of random texels in [0.1, 0.9] under an area light,
    three 64x64 views rendered by Mitsuba's direct integrator at 16 spp."""
    import numpy as np

    rng = np.random.default_rng(7)
    truth = rng.uniform(0.1, 0.9, (TEXTURED_QUAD_TEXELS, TEXTURED_QUAD_TEXELS, 3))
    return _textured_quad(mi, tmp_path_factory.mktemp("textured_quad"), truth.astype("f4"))


@pytest.fixture(scope="session")
def smooth_textured_quad(mi, tmp_path_factory):
    """The textured quad with a 64x64 texture that varies smoothly (a few waves of one to
    two periods across it, in [0.1, 0.9]): a texel about a pixel wide, so a small selection
    reads few of them, and their neighbours say much of the rest."""
    import numpy as np

    u, v = np.meshgrid(*(2 * np.pi * (np.arange(64) + 0.5) / 64,) * 2, indexing="xy")
    waves = [np.sin(u + c) * np.cos(2 * v - c) + 0.5 * np.cos(u - v + 2 * c) for c in range(3)]
    truth = 0.5 + 0.4 * np.stack(waves, -1) / 1.5
    return _textured_quad(mi, tmp_path_factory.mktemp("smooth_quad"), truth.astype("f4"))


def _textured_quad(mi, folder, truth):
    """Render the textured quad with ``truth: (H, W, 3)`` as its texture, and preprocess it:
    ``(scene.xml, points, truth)``."""
    import math

    import numpy as np

    from drprep_torch import load_scene, preprocess
    from drprep_torch.imageio import write_exr

    (folder / "floor.obj").write_text(
        "v -1 0 -1\nv 1 0 -1\nv 1 0 1\nv -1 0 1\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "vn 0 1 0\nf 1/1/1 4/4/1 3/3/1\nf 1/1/1 3/3/1 2/2/1\n"
    )
    write_exr(folder / "texture.exr", truth)
    positions = [(0.9 * math.sin(a), 0.9 * math.cos(a)) for a in (0.0, 2.1, 4.2)]
    sensors = "\n  ".join(
        TEXTURED_QUAD_SENSOR.format(k=k, x=x, z=z) for k, (x, z) in enumerate(positions)
    )
    xml = folder / "scene.xml"
    xml.write_text(TEXTURED_QUAD.format(sensors=sensors))
    scene = mi.load_file(str(xml))
    (folder / "images").mkdir()
    for k, sensor in enumerate(scene.sensors()):
        image = np.array(mi.render(scene, sensor=sensor, seed=k))
        write_exr(folder / "images" / f"cam{k}.exr", image[..., :3])
    points = preprocess(load_scene(xml, str(folder / "images" / "{name}.exr")), progress=False)
    return xml, points, truth
