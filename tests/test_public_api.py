"""The entry points a notebook uses: ``import hier_intent as hi; hi.read_trajair(...)``.

They are exported lazily (PEP 562): ``import hier_intent`` imports none of them, and the model
layer's entry points never pull in ``hier_intent.inference`` or ``hier_intent.learning``.
"""

from __future__ import annotations

import importlib
import inspect
import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

import hier_intent

ENTRY_POINTS = {
    "read_trajair": "hier_intent.io", "read_opensky": "hier_intent.io", "read_reports": "hier_intent.io",
    "read_dataset": "hier_intent.io", "read_any": "hier_intent.io", "simulate_dataset": "hier_intent.simulator.core",
    "load_airport": "hier_intent.airports", "NavigationModel": "hier_intent.navigation",
    "NavigationModelLearner": "hier_intent.learning.navigation_learner",
    "IntentTracker": "hier_intent.inference.tracker", "predict_reports": "hier_intent.inference.tracker",
    "IntentConfig": "hier_intent.inference.config",
    "faa_pattern_model": "hier_intent.faa_pattern",
    "plot_flights": "hier_intent.plotting", "plot_navigation_model": "hier_intent.plotting",
    "ContextEncoder": "hier_intent.context", "context_features": "hier_intent.context",
    "ContextPrior": "hier_intent.priors", "FunctionPrior": "hier_intent.priors", "LogLinearPrior": "hier_intent.priors",
    "PerCategoryPrior": "hier_intent.priors", "RunwayRulePrior": "hier_intent.priors",
    "CombinedPrior": "hier_intent.priors",
    "LogLinearPriorLearner": "hier_intent.learning.context_prior",
    "PerCategoryPriorLearner": "hier_intent.learning.context_prior",
}
MODEL_LAYER = [n for n, m in ENTRY_POINTS.items() if not m.startswith(("hier_intent.inference", "hier_intent.learning"))]


def test_every_entry_point_is_exported_and_is_its_module_object():
    assert set(ENTRY_POINTS) <= set(hier_intent.__all__)
    assert set(hier_intent.__all__) - set(ENTRY_POINTS) == {"__version__", "PROJECT"}
    for name, module in ENTRY_POINTS.items():
        assert getattr(hier_intent, name) is getattr(importlib.import_module(module), name), name
        assert name in dir(hier_intent)
    ns: dict = {}
    exec("from hier_intent import *", ns)
    assert set(ENTRY_POINTS) <= set(ns)


def test_unknown_names_raise_attribute_error():
    with pytest.raises(AttributeError, match="has no attribute 'read_everything'"):
        hier_intent.read_everything  # noqa: B018


def _fresh_modules(code: str) -> set[str]:
    """The modules a fresh interpreter has loaded after running ``code``."""
    probe = code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))\n"
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return set(json.loads(res.stdout.splitlines()[-1]))


def test_import_hier_intent_is_light():
    mods = _fresh_modules("import hier_intent")
    heavy = {"numpy", "pandas", "matplotlib", "torch", "pyro", "scipy", "sklearn"}
    assert not heavy & mods, heavy & mods
    assert not {m for m in mods if m.startswith("hier_intent.")}, sorted(m for m in mods if m.startswith("hier_intent."))


def test_model_layer_entry_points_do_not_import_the_upper_layers():
    mods = _fresh_modules("import hier_intent as hi\n" + "\n".join(f"hi.{n}" for n in MODEL_LAYER))
    assert {"hier_intent.io", "hier_intent.plotting", "hier_intent.simulator.core"} <= mods
    upper = sorted(m for m in mods if m.startswith(("hier_intent.inference", "hier_intent.learning")))
    assert not upper, upper
    assert "torch" not in mods  # the DBN's Pyro model is imported only when sampled


@pytest.fixture(scope="module")
def small_set():
    ap = hier_intent.load_airport("thesis")
    return ap, hier_intent.simulate_dataset(ap, 2, 1, np.random.default_rng(4))


def test_plot_helpers_return_figures_and_save_only_when_asked(small_set, tmp_path, monkeypatch):
    ap, ds = small_set
    monkeypatch.chdir(tmp_path)
    fig = hier_intent.plot_flights(ds.reports, ap, truth=ds.truth)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    n_flights = ds.reports["flight_id"].nunique()
    assert len(fig.axes[1].get_lines()) == 2 * n_flights + 2  # reports + truth per flight, 2 reference lines
    model = hier_intent.faa_pattern_model(ap)
    fig2 = hier_intent.plot_navigation_model(model, "thesis", tracks=ds.reports)
    assert isinstance(fig2, Figure) and len(fig2.axes) == 4
    assert list(tmp_path.iterdir()) == []  # nothing written without path=
    hier_intent.plot_navigation_model(model, ap, tmp_path / "sub" / "m.png")
    png = (tmp_path / "sub" / "m.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_readers_through_the_package_match_the_io_module(small_set, tmp_path):
    from hier_intent.io import write_dataset

    ap, ds = small_set
    write_dataset(tmp_path / "ds", ds.reports, ds.truth, ds.meta)
    reports, truth, airport = hier_intent.read_any(tmp_path / "ds")
    r2, t2, meta = hier_intent.read_dataset(tmp_path / "ds")
    assert airport == meta["airport"] == "thesis"
    pd.testing.assert_frame_equal(reports, r2)
    pd.testing.assert_frame_equal(truth, t2)
    pd.testing.assert_frame_equal(hier_intent.read_reports(tmp_path / "ds" / "reports.parquet"), r2)


def test_model_layer_entry_points_are_annotated():
    """Every parameter and the return of the model layer's exported functions carry a type hint."""
    for name in MODEL_LAYER:
        obj = getattr(hier_intent, name)
        if inspect.isclass(obj):
            continue
        sig = inspect.signature(obj)
        missing = [p.name for p in sig.parameters.values() if p.annotation is inspect.Parameter.empty]
        assert not missing, f"{name}: unannotated {missing}"
        assert sig.return_annotation is not inspect.Signature.empty, name
