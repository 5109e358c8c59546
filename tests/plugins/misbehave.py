"""A controller and an estimator that misbehave as :data:`PLAN` says, from time ``PLAN["t0"]`` on.

``PLAN["what"]`` is one of :data:`MISBEHAVIOURS`: return a value of the wrong type or shape, non-finite values, or
raise an exception (one of several types). Before ``t0`` they behave (hover voltages; the truth).
"""

from __future__ import annotations

import math

import numpy as np

from qsim import Estimate

PLAN = {"what": "nan", "t0": 0.1}

MISBEHAVIOURS = {
    "nan": lambda good: tuple(math.nan for _ in good),
    "inf": lambda good: tuple(math.inf for _ in good),
    "-inf": lambda good: (good[0], -math.inf, *good[2:]),
    "one_nan": lambda good: (*good[:-1], math.nan),
    "none": lambda good: None,
    "str": lambda good: "12 V",
    "short": lambda good: tuple(good[:2]),
    "long": lambda good: (*good, *good),
    "2x2": lambda good: [[1.0, 2.0], [3.0, 4.0]],
    "nested": lambda good: [list(good)],
    "dict": lambda good: {"u": good},
    "complex": lambda good: tuple(complex(v, 1.0) for v in good),
    "array_nan": lambda good: np.full(len(good), np.nan),
    "object": lambda good: object(),
}
RAISES = {"raise_value": ValueError, "raise_key": KeyError, "raise_zero": ZeroDivisionError,
          "raise_type": TypeError, "raise_runtime": RuntimeError, "raise_index": IndexError}
ALL = (*MISBEHAVIOURS, *RAISES)


def _misbehave(good, t):
    what = PLAN["what"]
    if t < PLAN["t0"]:
        return good
    if what in RAISES:
        raise RAISES[what](f"planned {what} at t = {t:.3f}")
    return MISBEHAVIOURS[what](good)


class Controller:
    """Hover voltages, then :data:`PLAN`'s misbehaviour."""

    def __init__(self, params, Ts, settings) -> None:
        self.u = (params.hover_voltage,) * 4

    def step(self, state, ref):
        return _misbehave(self.u, state.t)


class Estimator:
    """The truth, then :data:`PLAN`'s misbehaviour in its estimate's position (or in place of the estimate)."""

    kinds = ("truth",)

    def __init__(self, params, settings, initial, rng) -> None:
        self.x = None

    def update(self, kind, t_measured, sample) -> None:
        self.x = sample

    def estimate(self, t):
        x = self.x
        pos = _misbehave(tuple(x.position), t)
        if PLAN["what"] in ("none", "object", "str", "dict") and t >= PLAN["t0"]:
            return pos  # not an Estimate at all
        return Estimate(pos, x.velocity, x.rpy, x.rpy_rate)
