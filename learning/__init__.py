"""hier-intent learning: clustering, Baum–Welch and Pyro fitting of the navigation model.

Part of the ``hier-intent`` distribution (not the unrelated PyPI project of the same name).
Depends on ``hier_intent`` and ``inference``.
"""

PROJECT = "hier-intent"
