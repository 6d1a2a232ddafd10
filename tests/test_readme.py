"""The README's training examples run as printed and recover the scene's reflectances."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from .conftest import ROOT

HEADING = "## Training on the selected points"
ROW = re.compile(r"^(\S+)\s+\[([^\]]+)\] \(scene: \[([^\]]+)\]\)$", re.M)


def _blocks(language: str) -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text[text.index(HEADING) :]
    section = section[: section.index("\n## ", len(HEADING))]
    return re.findall(rf"```{language}\n(.*?)```", section, re.S)


def _run_python(code: str) -> str:
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(code, "README.md", "exec"), {})
    return printed.getvalue()


def _assert_within(printed: str, rows: int, rtol: float) -> None:
    found = ROW.findall(printed)
    assert len(found) == rows, printed
    for key, fitted, truth in found:
        fitted, truth = np.array(fitted.split(), float), np.array(truth.split(), float)
        np.testing.assert_allclose(fitted, truth, rtol=rtol, atol=2e-3, err_msg=key)


@pytest.mark.slow
def test_the_command_line_then_training_from_its_file_recovers_every_reflectance(
    mi, monkeypatch, tmp_path
):
    """The common route: ``drprep preprocess`` in a shell, then training from its file. The
    output folder is moved to a temporary one; nothing else is changed."""
    monkeypatch.chdir(ROOT)
    preprocessing, fitting = _blocks("bash")
    _run_bash(preprocessing, tmp_path)
    training = _blocks("python")[0].replace("out/", f"{tmp_path}/")
    _assert_within(_run_python(training), rows=4, rtol=0.02)
    # The one-command fit from the same file writes the fitted scene and its values.
    _run_bash(fitting, tmp_path)
    fitted = json.loads((tmp_path / "mitsuba_cbox_fit" / "fitted.json").read_text())
    white = fitted["values"]["white.reflectance.value"]
    np.testing.assert_allclose(white, [0.885809, 0.698859, 0.666422], rtol=0.02)
    assert (tmp_path / "mitsuba_cbox_fit" / "scene.xml").is_file()


def _run_bash(command: str, out: Path) -> None:
    """A README shell command, its ``out/`` folder moved to ``out``."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    command = command.replace("out/", f"{out}/")
    done = subprocess.run(["bash", "-c", command], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr


@pytest.mark.slow
def test_the_training_example_in_one_process_recovers_every_lit_reflectance(mi, monkeypatch):
    monkeypatch.chdir(ROOT)
    # every object but the unlit ceiling
    _assert_within(_run_python(_blocks("python")[1]), rows=6, rtol=0.02)


@pytest.mark.slow
def test_the_path_traced_example_recovers_every_lit_reflectance_through_prb(mi, monkeypatch):
    """Indirect light in every target, fitted by ``prb`` on a tenth of the rays: the white
    walls within 2 % (a direct-light model puts them 30-40 % high)."""
    monkeypatch.chdir(ROOT)
    _assert_within(_run_python(_blocks("python")[2]), rows=6, rtol=0.02)
