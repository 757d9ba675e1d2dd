"""The README's Python quick start runs as written (from the repository root).

The test takes the first ```python block after the "Quick start in Python" heading of README.md
and executes it in this process, in the repository root (the block reads the committed TrajAir
fixture ``tests/data/trajair_fixture`` by a path relative to the root), with the non-interactive
Agg backend so that ``plt.show()`` returns at once. The variable ``HIER_INTENT_README_SPLIT``, when
set, replaces the split directory the block names (e.g. to try a full ``7days1`` split by hand);
the default run uses the fixture and takes about ten seconds.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEADING = "## Quick start in Python"
SPLIT_LINE = re.compile(r'^split = "([^"]+)"', re.M)


def readme_python_block(text: str) -> str:
    """The first ```python fenced block after the Python quick-start heading."""
    start = text.index(HEADING)
    m = re.search(r"```python\n(.*?)```", text[start:], re.S)
    assert m, "no ```python block after the quick-start heading"
    return m.group(1)


def test_block_is_short_and_names_the_fixture():
    code = readme_python_block((ROOT / "README.md").read_text(encoding="utf-8"))
    lines = [ln for ln in code.splitlines() if ln.strip()]
    assert len(lines) <= 25, "the quick start should stay about 15 lines"
    m = SPLIT_LINE.search(code)
    assert m and (ROOT / m.group(1) / "train").is_dir(), "the split the README names must exist in the repository"
    for step in ("read_trajair", "NavigationModelLearner", "IntentTracker", "predict_reports", "plot_"):
        assert step in code, step


def test_readme_quickstart_runs(monkeypatch, capsys):
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    code = readme_python_block((ROOT / "README.md").read_text(encoding="utf-8"))
    split = os.environ.get("HIER_INTENT_README_SPLIT")
    if split:
        code = SPLIT_LINE.sub(f"split = {split!r}", code, count=1)
    monkeypatch.chdir(ROOT)
    namespace: dict = {"__name__": "readme_quickstart"}
    try:
        exec(compile(code, "README.md (Quick start in Python)", "exec"), namespace)
    finally:
        plt.close("all")
    printed = capsys.readouterr().out
    assert "ENU m" in printed
    pred = namespace["pred"]
    model = namespace["model"]
    assert len(pred) > 0 and set(pred.flight_id) <= set(namespace["test"].flight_id)
    assert pred.path_probability.between(0, 1).all()
    assert model.airport == "KBTP" and model.n_states > 1
    # the tracker streamed every test report and predicts a finite position at its last look-ahead
    out = namespace["out"]
    import numpy as np

    assert out.valid[0] and np.isfinite(out.prediction.mean[0, -1]).all()
