import os

from hypothesis import HealthCheck, settings

# Profiles: `ci` (bounded, derandomized: the README's test command) and `thorough` for long
# searches: FLEXRIG_HYPOTHESIS_PROFILE=thorough pytest
settings.register_profile("ci", max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("FLEXRIG_HYPOTHESIS_PROFILE", "ci"))
