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


import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """Compile (or load from the cache) numba's twins before any test runs, so that no timed
    flight pays a compilation stall in its first ticks. A no-op without numba."""
    from gcs_ptpf.core.warmup import warm_up

    warm_up()
