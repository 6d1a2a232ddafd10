"""Open Image Denoise on a camera's aligned multi-view estimates: the image prior that
non-local means lacks where a pixel has no like in its window.

Non-local means averages a pixel with those whose patches look alike, and a pixel that no
patch of its window resembles keeps its own value. On a texture at a few samples a pixel
those are mostly pixels that straddle a sharp edge (a grout line, a mortar joint, a
silhouette): their few samples of the pixel's coverage put them far off their reference,
further than the lighting's noise that the patches are judged by, so nothing matches them
(on the tiles' floor 3 % of the pixels, with a third of its squared error). Open Image
Denoise, trained on rendered images, knows what an edge looks like and completes it from
the pixels along it.

It is given, at each target, the mean of the own pixel and its aligned estimate (the own
pixel averaged with the other views' taps at its spot): less noisy than the image, and
sharper than the estimate alone, whose taps are read bilinearly and often from coarser
views, a blur that Open Image Denoise takes for noise and smooths further (the tiles'
bricks kept 0.85 of their reference's contrast on one camera from the estimates, 0.90 from
the mean). Around the targets it reads the camera's other observations' radiance, so the
surroundings are the scene's.

Its value is then treated as non-local means' is (:func:`.texture_filter.texture_cameras`):
rescaled per object and channel to the observed mean, kept within the own pixel's noise, and
blended with non-local means' by the evidence that found: a pixel whose window held ``w``
(its own weight 1) takes ``(w * nlm + k * oidn) / (w + k)``. A flat texel that found many
likes keeps the average of its likes; a pixel that found none takes Open Image Denoise's.

How far it may depart from the own pixel is decided per object in each camera
(:func:`intervals`). Open Image Denoise paints over marks that no other view resolves, and
there its departures all go one way (dark marks brightened), so the object keeps a narrow
interval; where they go both ways it is removing noise, much of it noise the curve
under-reads (a grout line's pixel, whose few samples straddle the line), and a narrow
interval would hand that noise back.

Where it runs is its own choice (:func:`denoiser_device`): on a machine with a CUDA GPU the
image is handed to Open Image Denoise's CUDA device even when the capture's tables stay on
the CPU, and on a cluster each worker looks for its own (:func:`task_device`). On two CPU
cores it costs about half a second an 800^2 camera, more than the rest of the texture
filter; a GPU takes that off the CPU.
"""

from __future__ import annotations

import torch

from .view_filters import box

#: Where :func:`denoiser_device` may run Open Image Denoise.
DEVICES = ("auto", "cpu", "cuda")

#: Pixels of context around a camera's targets that Open Image Denoise reads: its receptive
#: field is wide, and an image cut at the targets' edge would read as an edge.
CONTEXT = 32


def camera_prior(
    held: torch.Tensor,
    width: int,
    height: int,
    radiance: torch.Tensor,
    mine: torch.Tensor,
    pixel: torch.Tensor,
    aligned: torch.Tensor,
    denoiser: torch.device | None = None,
) -> torch.Tensor:
    """Open Image Denoise's value ``(k, 3) float64`` at a camera's targets, on their device.

    Args:
        held: ``(height * width,)`` the observation each pixel of the camera holds, -1 none.
        radiance: ``(M, 3)`` every observation's radiance (the image it is cut from).
        mine: ``(k,) int64`` the camera's targets; ``pixel: (k, 2)`` their continuous
            pixel positions; ``aligned: (k, 3)`` their aligned multi-view estimates. A
            target's pixel is given the mean of its own radiance and its estimate.
        denoiser: the device Open Image Denoise runs on (:func:`denoiser_device`); None,
            the targets'.
    """
    device = mine.device
    row, col, (top, left, bottom, right) = box(width, height, pixel, CONTEXT)
    cut = held.reshape(height, width)[top:bottom, left:right].long()
    image = torch.zeros(*cut.shape, 3, dtype=torch.float32, device=device)
    some = cut >= 0
    image[some] = radiance[cut[some]].float()
    image[row - top, col - left] = (0.5 * (radiance[mine].double() + aligned.double())).float()
    # Open Image Denoise takes only non-negative finite colour. The stages before keep
    # radiance so; this guard keeps a stray value from failing the whole camera.
    image = torch.nan_to_num(image, nan=0.0, posinf=0.0).clamp(min=0)
    denoised = _denoise(image.to(denoiser or device)).to(device)
    return denoised[row - top, col - left].double()


def denoiser_device(requested: str, data: torch.device) -> torch.device:
    """The device Open Image Denoise runs on for data on ``data``: ``"cpu"`` or ``"cuda"``
    as asked, or for ``"auto"`` the data's own CUDA device, else the current CUDA device
    where torch and Open Image Denoise both have one, else the CPU.

    Raises:
        ValueError: an unknown ``requested``, or ``"cuda"`` where torch or Open Image Denoise
            has no CUDA device.
    """
    if requested not in DEVICES:
        raise ValueError(f"oidn_device must be one of {', '.join(DEVICES)}, got {requested!r}")
    if requested == "cpu":
        return torch.device("cpu")
    if data.type == "cuda":
        return data
    if _cuda_denoiser():
        return torch.device("cuda", torch.cuda.current_device())
    if requested == "cuda":
        raise ValueError(
            "oidn_device must be auto or cpu where torch and Open Image Denoise see no CUDA "
            "device, got 'cuda'"
        )
    return torch.device("cpu")


def task_device(requested: str, data: torch.device, remote: bool) -> str:
    """What a camera's task is told to run Open Image Denoise on, for data on ``data``:
    decided once, here (:func:`denoiser_device`), so every camera's runs alike; but
    ``"auto"`` for tasks ``remote`` on other processes, whose machines need not have this
    one's GPU: each worker decides for itself."""
    if remote and requested == "auto":
        return requested
    return denoiser_device(requested, data).type


def _cuda_denoiser() -> bool:
    """Whether torch sees a CUDA device and Open Image Denoise's CUDA backend supports it."""
    if not torch.cuda.is_available():
        return False
    import pyoidn

    return bool(pyoidn.Device.is_cuda_available(torch.cuda.current_device()))


def intervals(
    departure: torch.Tensor,
    group: torch.Tensor,
    groups: int,
    interval: float,
    wide: float,
    sidedness: float,
) -> torch.Tensor:
    """``(k,) float64`` how many noise deviations each target's prior may depart from its
    own pixel: ``wide`` in a group whose far departures go both ways, ``interval`` in one
    whose far departures go one way.

    A prior that removes noise moves a pixel up as readily as down; one that erases a kind of
    feature (small dark marks that no patch repeats, which Open Image Denoise takes for noise)
    moves the pixels it erases all one way. So per group, over its targets that depart by more
    than ``interval``, the mean signed departure is taken: at ``sidedness`` or more in either
    direction the group keeps ``interval``, below it the prior is trusted to ``wide``. A group
    with no far departure keeps ``interval`` (it changes nothing there).

    Args:
        departure: ``(k,)`` the prior's log luminance less the own pixel's, in the own
            pixel's noise deviations. group: ``(k,) int64`` in ``[0, groups)``.
    """
    far = (departure.abs() > interval).double()
    zeros = torch.zeros(groups, dtype=torch.float64, device=departure.device)
    count = zeros.index_add(0, group, far)
    mean = zeros.index_add(0, group, far * departure.double()) / count.clamp(min=1)
    two_sided = (count > 0) & (mean.abs() < sidedness)
    chosen = torch.full_like(mean, interval).masked_fill_(two_sided, wide)
    return chosen[group]


def blended(
    nlm: torch.Tensor, prior: torch.Tensor, weight: torch.Tensor, prior_weight: float
) -> torch.Tensor:
    """``(weight * nlm + prior_weight * prior) / (weight + prior_weight)`` per target.

    ``nlm, prior: (k, 3)``; ``weight: (k,)`` non-local means' total weight at each target
    (its own 1 included; 0 where it did not filter)."""
    w = weight.to(nlm.dtype)[:, None]
    return (w * nlm + prior_weight * prior.to(nlm.dtype)) / (w + prior_weight)


def _denoise(image: torch.Tensor) -> torch.Tensor:
    """``(h, w, 3) float32`` HDR radiance through Open Image Denoise's RT filter, colour only,
    on the image's device: its CUDA device (on the current stream) for a CUDA tensor, its CPU
    device for the rest."""
    import pyoidn

    if image.device.type in ("cpu", "cuda"):
        return pyoidn.denoise(image.contiguous(), hdr=True)
    return pyoidn.denoise(image.cpu().contiguous(), hdr=True).to(image.device)
