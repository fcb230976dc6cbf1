"""Hypothesis profiles: `ci` draws the same examples on every run, so a red CI is
reproducible from its log; local runs keep exploring new examples (the default profile)."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
