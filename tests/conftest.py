"""Shared test settings."""

from hypothesis import settings

# no timed tests: the first example of a property test may include loading compiled functions
settings.register_profile("qsim", deadline=None)
settings.load_profile("qsim")
