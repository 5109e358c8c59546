"""The math functions of the hot paths, as two namespaces with the same names: ``MATH64`` (Python's ``math``,
on floats) and ``MATH32`` (numpy float32 in, float32 out), so the controller and the EKFs run in either
precision (``precision="float32"``, paper Section 8) with one code path. ``math.sin`` on a float32 would
return a float64: these keep single precision end to end (with NumPy ≥ 2's promotion rules, NEP 50)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

__all__ = ["MATH32", "MATH64", "wrap_pi"]

_TWO_PI = 2.0 * math.pi


def wrap_pi(a: float) -> float:
    """Angle in (−π, π]."""
    a = math.fmod(a + math.pi, _TWO_PI)
    if a <= 0.0:
        a += _TWO_PI
    return a - math.pi


class _Math32:
    _pi, _two_pi = np.float32(math.pi), np.float32(2.0 * math.pi)
    sin = staticmethod(lambda v: np.sin(np.float32(v)))
    cos = staticmethod(lambda v: np.cos(np.float32(v)))
    tan = staticmethod(lambda v: np.tan(np.float32(v)))
    asin = staticmethod(lambda v: np.arcsin(np.float32(v)))
    sqrt = staticmethod(lambda v: np.sqrt(np.float32(v)))
    exp = staticmethod(lambda v: np.exp(np.float32(v)))

    def wrap_pi(self, a):
        """Angle in (−π, π], in float32."""
        a = np.fmod(np.float32(a) + self._pi, self._two_pi)
        if a <= 0:
            a += self._two_pi
        return a - self._pi


MATH32 = _Math32()
MATH64 = SimpleNamespace(sin=math.sin, cos=math.cos, tan=math.tan, asin=math.asin, sqrt=math.sqrt, exp=math.exp,
                         wrap_pi=wrap_pi)
