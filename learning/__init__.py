"""``hier_intent.learning``: clustering, Baum–Welch and Pyro fitting of the navigation model.

Depends on :mod:`hier_intent` and :mod:`hier_intent.inference`. The experiments (reproduce,
scoring, reports, figures, commands) sit apart in :mod:`hier_intent.learning.experiments.reproduce`.
(Lives in the repository's top-level ``learning/`` directory, mapped into the namespace by
``pyproject.toml``.)
"""

PROJECT = "hier-intent"
