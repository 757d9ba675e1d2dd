"""hier-intent: pilot intent and trajectory prediction near uncontrolled airports from ADS-B.

A reimplementation (and extension) of C. D. Lowe, *Predicting Pilot Intent and Aircraft
Trajectory in Uncontrolled Airspace*, MIT S.M. thesis, 2014.

Packages: ``hier_intent`` (the model: types, units, frames, dynamics, measurement model,
simulator, data I/O), ``hier_intent.inference`` (estimation, change points, intent inference,
prediction) and ``hier_intent.learning`` (clustering, Baum–Welch, Pyro fitting). Imports flow
one way: ``hier_intent`` ← ``inference`` ← ``learning``.

The entry points a notebook needs are importable from here::

    import numpy as np
    import hier_intent as hi

    ap = hi.load_airport("thesis")
    ds = hi.simulate_dataset(ap, 20, 5, np.random.default_rng(0))
    learner = hi.NavigationModelLearner(ap, rng=0).fit(ds.reports)
    pred = hi.predict_reports(learner.model_, ds.reports)
    hi.plot_navigation_model(learner.model_, ap, tracks=ds.reports)   # a matplotlib Figure

They are loaded lazily (PEP 562 module ``__getattr__``): ``import hier_intent`` imports none of
them, and the model layer never imports :mod:`hier_intent.inference` or
:mod:`hier_intent.learning` at import time — only the first access of
``hier_intent.IntentTracker`` (say) imports its module.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"
PROJECT = "hier-intent"

#: Public name → the module that defines it (strings: nothing is imported until first use).
_EXPORTS: dict[str, str] = {
    # data
    "read_any": "hier_intent.io",
    "read_dataset": "hier_intent.io",
    "read_opensky": "hier_intent.io",
    "read_reports": "hier_intent.io",
    "read_trajair": "hier_intent.io",
    "load_airport": "hier_intent.airports",
    "simulate_dataset": "hier_intent.simulator.core",
    # models
    "NavigationModel": "hier_intent.navigation",
    "faa_pattern_model": "hier_intent.faa_pattern",
    "NavigationModelLearner": "hier_intent.learning.navigation_learner",
    # context priors (docs/priors.md)
    "ContextEncoder": "hier_intent.context",
    "context_features": "hier_intent.context",
    "ContextPrior": "hier_intent.priors",
    "FunctionPrior": "hier_intent.priors",
    "LogLinearPrior": "hier_intent.priors",
    "PerCategoryPrior": "hier_intent.priors",
    "RunwayRulePrior": "hier_intent.priors",
    "CombinedPrior": "hier_intent.priors",
    "LogLinearPriorLearner": "hier_intent.learning.context_prior",
    "PerCategoryPriorLearner": "hier_intent.learning.context_prior",
    # inference
    "IntentConfig": "hier_intent.inference.config",
    "IntentTracker": "hier_intent.inference.tracker",
    "predict_reports": "hier_intent.inference.tracker",
    # figures
    "plot_flights": "hier_intent.plotting",
    "plot_navigation_model": "hier_intent.plotting",
}

__all__ = ["__version__", "PROJECT", *_EXPORTS]

if TYPE_CHECKING:  # for type checkers and IDEs only; never executed
    from hier_intent.airports import load_airport
    from hier_intent.context import ContextEncoder, context_features
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.inference.config import IntentConfig
    from hier_intent.inference.tracker import IntentTracker, predict_reports
    from hier_intent.io import read_any, read_dataset, read_opensky, read_reports, read_trajair
    from hier_intent.learning.context_prior import LogLinearPriorLearner, PerCategoryPriorLearner
    from hier_intent.learning.navigation_learner import NavigationModelLearner
    from hier_intent.navigation import NavigationModel
    from hier_intent.plotting import plot_flights, plot_navigation_model
    from hier_intent.priors import (CombinedPrior, ContextPrior, FunctionPrior, LogLinearPrior, PerCategoryPrior,
                                    RunwayRulePrior)
    from hier_intent.simulator.core import simulate_dataset


def __getattr__(name: str) -> Any:
    """Import a public entry point on first access (PEP 562) and cache it in the module."""
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
