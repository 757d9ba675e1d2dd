"""``hier_intent.inference``: state and mode estimation, change points, intent inference, prediction.

The fast deterministic inference path of the model in :mod:`hier_intent` (thesis ch. 3–5), plus
the exact and approximate engines on the explicit DBN. Depends on the model layer only; never
on :mod:`hier_intent.learning`. (Lives in the repository's top-level ``inference/`` directory,
mapped into the namespace by ``pyproject.toml``.)
"""

PROJECT = "hier-intent"
