"""The reference the guidance block hands the controller each control sample: :class:`Reference`.

A leaf module (it imports nothing of qsim), so that the guidance block (the reference filter, the trajectories)
and the controllers share the type without importing each other: ``qsim.control`` and
``qsim.control.backstepping`` re-export it.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

__all__ = ["Reference", "NO_HIGHER"]

_new_tuple = tuple.__new__


class Reference(NamedTuple):
    """Desired ξ_d, ξ̇_d, ξ̈_d in K_E [m, m/s, m/s²] and Ψ_d, Ψ̇_d, Ψ̈_d [rad, rad/s, rad/s²]; optionally the
    jerk ξ⃛_d [m/s³] and snap ξ⁗_d [m/s⁴] in K_E (3 floats each), None when the source does not give them.

    The reference filter W(s) of eq. (64) gives neither (``jerk = snap = None``); a flat-output trajectory
    (:mod:`qsim.guidance.trajectory`) gives both, and a controller that can use them (SE(3): Ω_d from the
    jerk) does. Built in hot paths with ``tuple.__new__(Reference, items)``: such a site must pass all 8 items
    (:data:`NO_HIGHER` is the tail of a reference without them), or the attribute access of the missing ones
    raises ``IndexError``.
    """

    pos: Sequence[float]
    vel: Sequence[float]
    acc: Sequence[float]
    yaw: float
    yaw_rate: float
    yaw_acc: float
    jerk: Sequence[float] | None = None
    snap: Sequence[float] | None = None

    @classmethod
    def from_filter(cls, outputs) -> "Reference":
        """From :meth:`qsim.guidance.ReferenceFilter.outputs` with channels (x, y, z, Ψ) (no jerk, no snap)."""
        y, yd, ydd = outputs
        return _new_tuple(cls, (y[:3], yd[:3], ydd[:3], y[3], yd[3], ydd[3], None, None))

    @classmethod
    def hold(cls, pos, yaw: float) -> "Reference":
        """A constant set point (all derivatives zero; jerk and snap None, as the filter's)."""
        return cls(tuple(float(v) for v in pos), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), float(yaw), 0.0, 0.0)


NO_HIGHER = (None, None)  # (jerk, snap) of a reference that has neither
