"""Test-wide settings.

Hypothesis draws its examples from a fixed seed in the default run (profile ``ci``), so a test run
is the same every time; ``HYPOTHESIS_PROFILE=explore`` draws new random examples (use it to hunt
for failures, then pin each one with ``@example``).
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
