"""hier-intent inference: state and mode estimation, change points, intent inference, prediction.

Part of the ``hier-intent`` distribution (not the unrelated PyPI project of the same name).
Depends on ``hier_intent`` only; never on ``learning``.
"""

PROJECT = "hier-intent"
