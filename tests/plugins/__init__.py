"""Plugins the tests fly: controllers and estimators that misbehave on purpose."""
