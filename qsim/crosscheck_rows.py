"""The row of a cross-check table (``qsim crosscheck``): one quantity, analytic against MuJoCo, with its tolerance.

The checks of :mod:`qsim.crosscheck`, :mod:`qsim.crosscheck_aero` and :mod:`qsim.faults.vibration` build
their rows here, so none of them imports another to make a row. Light: only the standard library.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Row", "row", "rel"]


@dataclass
class Row:
    """``analytic`` and ``mujoco`` in ``unit``; ``deviation`` (same unit, or relative when the quantity says so)
    passes when it is at most ``tolerance``; ``reason`` gives the tolerance's physical cause."""

    effect: str
    quantity: str
    analytic: float
    mujoco: float
    deviation: float
    tolerance: float | None  # None: reported, not checked
    unit: str
    reason: str

    @property
    def passed(self) -> bool | None:
        if self.tolerance is None:
            return None
        return bool(math.isfinite(self.deviation) and self.deviation <= self.tolerance)


def row(effect, quantity, analytic, mujoco_value, tol, unit, reason, deviation=None) -> Row:
    """A :class:`Row`; ``deviation`` defaults to ``|mujoco_value − analytic|``."""
    dev = abs(mujoco_value - analytic) if deviation is None else deviation
    return Row(effect, quantity, float(analytic), float(mujoco_value), float(dev), tol, unit, reason)


def rel(a: float, b: float) -> float:
    """``|b − a| / |a|``: the deviation of ``b`` relative to ``a``."""
    return abs(b - a) / abs(a)
