"""Test configuration: seeded, reproducible property tests.

Hypothesis runs derandomised (a fixed seed per test) so that CI is deterministic; set
``HYPOTHESIS_PROFILE=fuzz`` (``make fuzz``) to search with fresh randomness and many more
examples.
"""

import os

from hypothesis import HealthCheck, settings

settings.register_profile("ci", derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", derandomize=False, deadline=None, max_examples=5000,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
