"""The preprocess-then-train flow as users run it: the CLI once, then training processes that
start from its points file alone."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from .conftest import ROOT

CBOX = ROOT / "data" / "mitsuba_cbox"

#: A training run in a fresh process: the points file, the Dataset, a few torch steps
#: through Mitsuba, the hook with full renders, a reselection, the state saved and resumed.
TRAIN = textwrap.dedent(
    """
    import json, sys
    import torch
    import drprep_torch
    from drprep_torch.training.mitsuba_rays import worst_relative_error

    points_file, xml, state_file = sys.argv[1:4]
    points = drprep_torch.DRPoints.load(points_file)
    ds = drprep_torch.DRPointDataset(points)  # the selection the CLI made (--fraction)
    model = drprep_torch.MitsubaRays(xml, spp=2, render_spp=4, defines={"res": 96})
    truth = model.named_values()
    for value in model.values:
        value.data.fill_(0.5)
    start_error = worst_relative_error(model.named_values(), truth)
    optimizer = torch.optim.Adam(model.parameters(), lr=0.05)
    hook = drprep_torch.ReselectOnPlateau(ds, render_fn=model.render, patience=1)
    losses = []
    for batch in drprep_torch.batch_loader(ds, batch_size=2048, num_workers=1):
        radiance = model(batch["origin"], batch["direction"])
        error = ((radiance - batch["radiance"]) ** 2).sum(dim=1)
        loss = (batch["weight"] * error).sum() / batch["weight"].sum()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss))
    fired = [hook.step(), hook.step()]  # a render, then the same loss again: a plateau
    torch.save({"dataset": ds.state_dict(), "hook": hook.state_dict()}, state_file)

    resumed = drprep_torch.DRPointDataset(drprep_torch.DRPoints.load(points_file))
    resumed_hook = drprep_torch.ReselectOnPlateau(resumed, render_fn=model.render)
    state = torch.load(state_file)
    resumed.load_state_dict(state["dataset"])
    resumed_hook.load_state_dict(state["hook"])
    # The same from MitsubaRenderer's renders of the XML's own BSDFs.
    renderer = drprep_torch.MitsubaRenderer(xml, spp=4, defines={"res": 96})
    other = drprep_torch.ReselectOnPlateau(resumed, render_fn=renderer.render_sensors)
    true_loss = other.full_image_loss(renderer.render_sensors())
    other.reselect()
    print(json.dumps({
        "cameras": ds.num_cameras,
        "has_views": points.has_views,
        "keys": model.keys,
        "losses": losses,
        "start_error": start_error,
        "error": worst_relative_error(model.named_values(), truth),
        "fired": fired,
        "reselections": len(hook.history),
        "samples": [len(ds), len(resumed)],
        "same_selection": bool(torch.equal(ds.selected_points, resumed.selected_points)),
        "same_history": resumed_hook.history == hook.history,
        "samples_of_camera_0": int(resumed.camera_samples(0)["camera"].numel()),
        "true_loss": true_loss,
        "fitted_loss": hook.last_loss,
        "samples_after_renderer": len(resumed),
    }))
    """
)


@pytest.mark.slow
def test_the_cli_then_training_from_its_points_file_in_a_fresh_process(mi, tmp_path):
    out = tmp_path / "out"
    preprocess = [
        sys.executable, "-m", "drprep_torch.cli", "preprocess", "data/mitsuba_cbox/cbox.xml",
        "--define", "res=96", "--images", "data/mitsuba_cbox/images/{name}.exr",
        "--fraction", "0.1", "--no-progress", "--out", str(out),
    ]  # fmt: skip
    done = subprocess.run(preprocess, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    script = tmp_path / "train.py"
    script.write_text(TRAIN)
    train = [
        sys.executable, str(script), str(out / "points.safetensors"), str(CBOX / "cbox.xml"),
        str(tmp_path / "state.pt"),
    ]  # fmt: skip
    done = subprocess.run(train, cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["cameras"] == 4 and not result["has_views"]
    assert "light.reflectance.value" not in result["keys"] and len(result["keys"]) == 4
    # A few steps from 0.5 move every reflectance toward the scene's.
    assert len(result["losses"]) >= 2 and result["losses"][-1] < result["losses"][0]
    assert result["error"] < result["start_error"]
    assert result["fired"] == [False, True] and result["reselections"] == 1
    assert result["samples"][0] == result["samples"][1] > 0
    assert result["same_selection"] and result["same_history"]
    assert result["samples_of_camera_0"] > 0
    # The scene's own reflectances explain the images better than a few steps from 0.5.
    assert 0 < result["true_loss"] < result["fitted_loss"]
    assert result["samples_after_renderer"] > 0
