"""Benchmark the multi-view denoiser against Intel Open Image Denoise and a bilateral filter.

    python scripts/bench_denoise.py [CONFIG ...]   (default: the five fixtures)
    python scripts/bench_denoise.py --oidn-prior   (with Open Image Denoise's texture prior)

On the same noisy fixture images it runs: this package's stages (mixed pixels, noise and
highlights, multi-view denoising, per-view detail, the blend of mixed pixels), OIDN (pyoidn,
HDR mode) on colour alone and with albedo and normal buffers from the hit buffers, and
kornia's bilateral filter.
Every result is compared with the reference images over the direct-lit pixels (relMSE, PSNR)
and per object and camera (mean bias, ratio of the standard deviation to the reference's,
chromaticity error, relMSE, beside the noisy input's relMSE). The worst-case figures are over
the object regions of at least ``--min-pixels`` direct-lit pixels (smaller ones are listed,
not ranked); an object whose relMSE exceeds the noisy input's is listed in
``worse_than_noisy``. Prints JSON;
seconds are per image, the median of ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENES = (
    "cornell_box.yaml",
    "still_life.yaml",
    "glossy_sphere.yaml",
    "textured.yaml",
    "tiles.yaml",
)


def timed(fn, repeat: int):
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return result, statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("configs", nargs="*", default=[str(ROOT / "configs" / n) for n in SCENES])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--min-pixels", type=int, default=200)
    parser.add_argument(
        "--oidn-prior",
        action="store_true",
        help="this package's stages with Open Image Denoise's prior on textured objects",
    )
    args = parser.parse_args()
    scenes = {
        Path(c).stem: bench_scene(c, args.repeat, args.min_pixels, args.oidn_prior)
        for c in args.configs
    }
    print(json.dumps({"scenes": scenes}, indent=2))


def bench_scene(config: str, repeat: int, min_pixels: int, oidn_prior: bool = False) -> dict:
    import kornia
    import pyoidn

    from drprep_torch import PreprocessConfig, load_scene, preprocess
    from drprep_torch.imageio import read_exr
    from drprep_torch.region_stats import region_statistics
    from drprep_torch.stages.denoising import Denoise, denoised_images
    from drprep_torch.stages.mixed_pixels import detect_mixed
    from drprep_torch.stages.mixed_reconstruction import reconstruct_mixed
    from drprep_torch.stages.noise import detect_noise
    from drprep_torch.stages.view_detail import OIDN_PRIOR_WEIGHT, ViewDetailConfig, view_detail

    scene = load_scene(config)
    formed = preprocess(scene, PreprocessConfig(multi_view=False), progress=False)
    cameras = len(scene.cameras)
    noisy = [torch.from_numpy(image) for image in scene.images]
    references = [torch.from_numpy(read_exr(c.reference)) for c in scene.cameras]

    def ours():
        denoised = Denoise(scene=scene)(detect_noise(detect_mixed(formed), scene.lights))
        detail = ViewDetailConfig(oidn_weight=OIDN_PRIOR_WEIGHT if oidn_prior else 0.0)
        per_view = view_detail(denoised, detail, lights=scene.lights)
        return denoised_images(reconstruct_mixed(per_view, scene))

    def oidn(aux: bool):
        out = []
        for c, image in enumerate(scene.images):
            view = formed.views[c]
            if not aux:
                out.append(torch.from_numpy(pyoidn.denoise(image, hdr=True)))
                continue
            # Albedo from the hit buffers: each object's mean colour, normalised (the scene's
            # reflectances are unknown to a preprocessor); normals straight from the buffers.
            albedo = np.zeros_like(image)
            objects = view.object_id.numpy()
            for o in range(len(scene.objects)):
                mask = objects == o
                if mask.any():
                    colour = image[mask].mean(axis=0)
                    albedo[mask] = colour / max(colour.max(), 1e-12)
            normal = view.normal.numpy().astype(np.float32)
            out.append(
                torch.from_numpy(pyoidn.denoise(image, albedo, normal, hdr=True, clean_aux=True))
            )
        return out

    def bilateral():
        out = []
        for image in noisy:
            scale = float(image.mean())
            tensor = (image / scale).permute(2, 0, 1)[None]
            blurred = kornia.filters.bilateral_blur(tensor, (5, 5), 0.5, (1.5, 1.5))
            out.append(blurred[0].permute(1, 2, 0) * scale)
        return out

    methods = {
        "drprep_multi_view": ours,
        "oidn_colour": lambda: oidn(False),
        "oidn_albedo_normal": lambda: oidn(True),
        "kornia_bilateral": bilateral,
        "noisy_input": lambda: noisy,
    }

    def regions():
        """(camera, object name, mask) of every object's direct-lit pixels in every camera."""
        for c, camera in enumerate(scene.cameras):
            view = formed.views[c]
            for o, name in enumerate(scene.object_names):
                mask = view.direct & (view.object_id == o)
                if mask.any():
                    yield c, f"{camera.name}/{name}", mask

    noisy_relmse = {
        key: region_statistics(noisy[c][mask], references[c][mask])["relmse"]
        for c, key, mask in regions()
    }
    results = {}
    for name, fn in methods.items():
        images, seconds = timed(fn, repeat)
        per_camera, per_object = [], {}
        for c, camera in enumerate(scene.cameras):
            direct = formed.views[c].direct
            stats = region_statistics(images[c][direct], references[c][direct])
            per_camera.append(
                {"camera": camera.name, "relmse": stats["relmse"], "psnr": stats["psnr"]}
            )
        for c, key, mask in regions():
            got = region_statistics(images[c][mask], references[c][mask])
            ref = region_statistics(references[c][mask])
            per_object[key] = {
                "pixels": int(mask.sum()),
                "mean_bias": got["mean"] / ref["mean"] - 1.0,
                "std_ratio": got["std"] / ref["std"],
                "xy_error": max(abs(got["x"] - ref["x"]), abs(got["y"] - ref["y"])),
                "relmse": got["relmse"],
                "noisy_relmse": noisy_relmse[key],
            }
        ranked = [r for r in per_object.values() if r["pixels"] >= min_pixels]
        results[name] = {
            "seconds_per_image": seconds / cameras,
            "relmse_direct": statistics.median(p["relmse"] for p in per_camera),
            "psnr_direct": statistics.median(p["psnr"] for p in per_camera),
            "worst_abs_mean_bias": max(abs(r["mean_bias"]) for r in ranked),
            "worst_std_ratio_error": max(abs(r["std_ratio"] - 1) for r in ranked),
            "worst_xy_error": max(r["xy_error"] for r in ranked),
            "worse_than_noisy": [
                k for k, r in per_object.items() if r["relmse"] > r["noisy_relmse"]
            ],
            "per_camera": per_camera,
            "per_object": per_object,
        }
    return {"config": config, "methods": results}


if __name__ == "__main__":
    main()
