"""Shared test settings.

Hypothesis runs derandomised (a fixed example sequence per test), so a CI run cannot fail on a
new random counterexample that the previous run did not see; set HYPOTHESIS_PROFILE=explore to
search with fresh randomness locally.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", deadline=None, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
