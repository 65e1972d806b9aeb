"""Hypothesis profiles: `ci` (default, fast) and `thorough` (long runs: --hypothesis-profile=thorough).
Tests that are not hypothesis tests read the profile too (max_examples > 100 means thorough): the
shield suite then explores freely, and tests/test_falsify.py's search gets 200 episodes a shape."""

from hypothesis import HealthCheck, settings

settings.register_profile("ci", max_examples=40, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", max_examples=1000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci")
