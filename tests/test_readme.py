"""The README's training example runs as printed and recovers the scene's reflectances."""

from __future__ import annotations

import contextlib
import io
import re

import numpy as np
import pytest

from .conftest import ROOT


def _block_after(heading: str) -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index(heading) :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.mark.slow
def test_the_training_example_recovers_every_lit_reflectance(mi, monkeypatch):
    monkeypatch.chdir(ROOT)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(_block_after("## Training on the selected points"), "README.md", "exec"), {})
    rows = re.findall(r"^(\S+)\s+\[([^\]]+)\] \(scene: \[([^\]]+)\]\)$", printed.getvalue(), re.M)
    assert len(rows) == 6, printed.getvalue()  # every object but the unlit ceiling
    for key, fitted, truth in rows:
        fitted, truth = np.array(fitted.split(), float), np.array(truth.split(), float)
        np.testing.assert_allclose(fitted, truth, rtol=0.02, atol=2e-3, err_msg=key)
