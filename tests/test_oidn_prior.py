"""Open Image Denoise's prior on a camera's aligned estimates: read from and written back to
the right pixels, and blended with non-local means by the weight it found."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from drprep_torch.stages import oidn_prior
from drprep_torch.stages.oidn_prior import blended, camera_prior, denoiser_device, intervals


def _step_camera(rng, width=96, height=64):
    """A camera whose every pixel holds an observation: radiance 1 left of column 40 and
    0.2 right of it, with 20 % noise; the targets are a random quarter of the pixels."""
    cols = np.tile(np.arange(width), height)
    truth = np.where(cols < 40, 1.0, 0.2)[:, None].repeat(3, axis=1)
    radiance = torch.from_numpy(truth * rng.uniform(0.8, 1.2, truth.shape))
    held = torch.arange(width * height, dtype=torch.int32)
    mine = torch.from_numpy(np.flatnonzero(rng.random(width * height) < 0.25))
    pixel = torch.stack([mine % width, mine // width], dim=1).double() + 0.5
    return held, radiance, mine, pixel, torch.from_numpy(truth)


def test_the_prior_reads_and_writes_each_target_at_its_own_pixel(rng):
    """A step edge: every target comes back on its own side of it, close to the truth there
    (a row and column swapped or shifted would put targets on the wrong side)."""
    width, height = 96, 64
    held, radiance, mine, pixel, truth = _step_camera(rng, width, height)
    aligned = truth[mine].clone()  # at the truth: its mean with the own pixel halves the noise
    got = camera_prior(held, width, height, radiance, mine, pixel, aligned)
    assert got.shape == (len(mine), 3) and got.dtype == torch.float64
    col = mine % width
    far = (col < 36) | (col > 43)  # a few pixels from the edge, which is softened
    relative = (got[far] - truth[mine][far]).abs() / truth[mine][far]
    assert float(relative.mean()) < 0.05
    noisy = (radiance[mine][far] - truth[mine][far]).abs() / truth[mine][far]
    assert float(relative.mean()) < 0.5 * float(noisy.mean())


def test_the_prior_sees_only_the_targets_bounding_box_widened_by_its_context(rng):
    """Targets in one corner of a large camera: the answer is the one a camera cut to them
    gives, as the image outside the box and its context is never read."""
    width, height = 300, 200
    held = torch.arange(width * height, dtype=torch.int32)
    radiance = torch.from_numpy(rng.uniform(0.5, 1.5, (width * height, 3)))
    rows, cols = np.meshgrid(np.arange(10, 30), np.arange(20, 50), indexing="ij")
    mine = torch.from_numpy((rows * width + cols).ravel())
    pixel = torch.stack([mine % width, mine // width], dim=1).double() + 0.5
    aligned = radiance[mine] * 0.9
    got = camera_prior(held, width, height, radiance, mine, pixel, aligned)
    radiance_far = radiance.clone().reshape(height, width, 3)
    radiance_far[100:, 150:] = 50.0  # far outside the box and its 32 pixels of context
    again = camera_prior(held, width, height, radiance_far.reshape(-1, 3), mine, pixel, aligned)
    torch.testing.assert_close(got, again)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_on_a_cuda_device_the_prior_runs_there_and_agrees_with_the_cpu(rng):
    width, height = 96, 64
    held, radiance, mine, pixel, truth = _step_camera(rng, width, height)
    aligned = truth[mine].clone()
    on_cpu = camera_prior(held, width, height, radiance, mine, pixel, aligned)
    cuda = [t.cuda() for t in (held, radiance, mine, pixel, aligned)]
    on_cuda = camera_prior(cuda[0], width, height, *cuda[1:])
    assert on_cuda.device.type == "cuda"
    # One network, two devices' kernels: the same values to well within the noise removed.
    torch.testing.assert_close(on_cuda.cpu(), on_cpu, rtol=2e-2, atol=2e-3)
    # The capture on the CPU, the denoiser on the GPU (as `auto` chooses on such a machine).
    gpu = oidn_prior.denoiser_device("auto", torch.device("cpu"))
    assert gpu.type == "cuda"
    handed = camera_prior(held, width, height, radiance, mine, pixel, aligned, gpu)
    assert handed.device.type == "cpu"
    torch.testing.assert_close(handed, on_cpu, rtol=2e-2, atol=2e-3)


def test_the_image_is_denoised_on_the_device_asked_and_the_values_come_back_to_the_targets(
    rng, monkeypatch
):
    """A GPU denoiser with the capture on the CPU: the cut image goes to the denoiser's
    device, and what it returns is read at the targets and brought back to theirs. The
    ``meta`` device stands in for a GPU: nothing is computed there, only moved."""
    width, height = 96, 64
    held, radiance, mine, pixel, truth = _step_camera(rng, width, height)
    seen = []

    def denoise(image):
        seen.append(image.device)
        return (
            torch.arange(image[..., 0].numel(), dtype=torch.float32)
            .reshape(*image.shape[:2], 1)
            .expand(*image.shape[:2], 3)
        )  # each pixel its index in the cut image

    monkeypatch.setattr(oidn_prior, "_denoise", denoise)
    meta = torch.device("meta")
    got = camera_prior(held, width, height, radiance, mine, pixel, truth[mine], meta)
    assert seen == [meta] and got.device == mine.device
    # Every pixel holds an observation, so the cut is the whole camera: index = pixel.
    assert torch.equal(got[:, 0], mine.double())


def test_auto_takes_a_cuda_gpu_only_where_torch_and_open_image_denoise_both_have_one(
    monkeypatch,
):
    cpu = torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.setattr(oidn_prior, "_cuda_denoiser", lambda: False)
    assert denoiser_device("auto", cpu) == cpu
    with pytest.raises(
        ValueError,
        match="oidn_device must be auto or cpu where torch and Open Image Denoise see no",
    ):
        denoiser_device("cuda", cpu)
    monkeypatch.setattr(oidn_prior, "_cuda_denoiser", lambda: True)
    assert denoiser_device("auto", cpu) == torch.device("cuda", 0)
    assert denoiser_device("cuda", cpu) == torch.device("cuda", 0)
    assert denoiser_device("cpu", cpu) == cpu  # asked for: kept, GPU or not
    # Decided once for this process's tasks; a cluster's workers each decide for "auto".
    assert oidn_prior.task_device("auto", cpu, remote=False) == "cuda"
    assert oidn_prior.task_device("auto", cpu, remote=True) == "auto"
    assert oidn_prior.task_device("cpu", cpu, remote=True) == "cpu"
    on_gpu = torch.device("cuda", 1)
    assert denoiser_device("auto", on_gpu) == on_gpu  # the capture's own GPU first
    assert denoiser_device("cpu", on_gpu) == cpu
    with pytest.raises(ValueError, match="oidn_device must be one of auto, cpu, cuda, got 'gpu'"):
        denoiser_device("gpu", cpu)


def test_a_pixel_with_no_likes_takes_the_prior_and_one_with_many_keeps_its_average():
    nlm = torch.tensor([[1.0, 1.0, 1.0], [1.0, 2.0, 3.0], [4.0, 4.0, 4.0]], dtype=torch.float64)
    prior = torch.tensor([[3.0, 3.0, 3.0], [3.0, 2.0, 1.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    weight = torch.tensor([0.0, 8.0, 72.0], dtype=torch.float64)
    got = blended(nlm, prior, weight, 8.0)
    torch.testing.assert_close(got[0], prior[0])  # not filtered: the prior alone
    torch.testing.assert_close(got[1], torch.tensor([2.0, 2.0, 2.0], dtype=torch.float64))
    torch.testing.assert_close(got[2], 0.9 * nlm[2])


def test_a_group_whose_far_pixels_move_both_ways_gets_the_wide_interval(rng):
    """Four groups of 4000 targets, departures in noise deviations: noise removed (both
    ways) is trusted to the wide interval; dark marks erased (one way up) or bright ones (one
    way down), and a group with no far departure, keep the narrow one."""
    n = 4000
    both = torch.from_numpy(rng.normal(0.2, 1.5, n))  # a little up: the log's skew
    up = torch.from_numpy(
        np.where(rng.random(n) < 0.1, rng.uniform(3, 6, n), rng.normal(0, 0.5, n))
    )
    down = -up
    calm = torch.from_numpy(rng.uniform(-1.0, 1.0, n))
    departure = torch.cat([both, up, down, calm])
    group = torch.arange(4).repeat_interleave(n)
    got = intervals(departure, group, 5, interval=1.5, wide=4.0, sidedness=2.7)
    assert got.shape == (4 * n,) and got.dtype == torch.float64
    assert got[group == 0].eq(4.0).all()
    for g in (1, 2, 3):
        assert got[group == g].eq(1.5).all(), g
