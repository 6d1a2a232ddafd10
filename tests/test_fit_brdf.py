"""scripts/fit_brdf.py: Lambertian albedos fitted on the top 10 % match Mitsuba's reflectances."""

from __future__ import annotations

import argparse
import importlib.util
import json

import pytest
import torch

from drprep_torch import DRPointDataset, load_scene, preprocess

from .conftest import ROOT

DIRECT = ROOT / "configs" / "cornell_box_direct.yaml"


@pytest.fixture(scope="module")
def fit_brdf():
    spec = importlib.util.spec_from_file_location("fit_brdf", ROOT / "scripts" / "fit_brdf.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def direct():
    scene = load_scene(DIRECT)
    materials = json.loads((ROOT / "data" / "cornell_box_direct" / "materials.json").read_text())
    return scene, preprocess(scene, progress=False), materials["objects"]


def _assert_within_2_percent(table):
    fitted = [name for name, row in table.items() if row["samples"]]
    assert set(fitted) >= {"floor", "back_wall", "green_wall", "red_wall", "short_box", "tall_box"}
    for name in fitted:
        for error in table[name]["relative_error"]:
            assert abs(error) < 0.02, (name, table[name])


def test_top_ten_percent_recovers_every_albedo_within_2_percent(fit_brdf, direct):
    scene, points, materials = direct
    torch.manual_seed(0)
    ds = DRPointDataset(points, fraction=0.1)
    model = fit_brdf.DirectLighting(points, fit_brdf.light_centres(scene))
    result = fit_brdf.fit(ds, model, max_iterations=2000)
    assert result["converged"]
    _assert_within_2_percent(fit_brdf.albedo_table(points, ds, model, materials))


def test_a_bad_start_is_rescued_by_reselection_on_mitsuba_renders(mi, fit_brdf, direct):
    scene, points, materials = direct
    args = argparse.Namespace(
        bad_start_fraction=0.1,
        render_spp=8,
        lr=0.05,
        max_iterations=2000,
        check_every=10,
        max_reselections=1,
    )
    out = fit_brdf.bad_start(points, scene, materials, args)
    (first,) = out["reselections"]
    assert first["changed"] > 0.9  # from the dimmest points to the brightest
    first_loss, last_loss = out["full_loss_first_last"]
    assert last_loss < first_loss / 10
    _assert_within_2_percent(out["objects"])
