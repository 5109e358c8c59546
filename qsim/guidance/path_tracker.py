"""Waypoint switching of eq. (62)-(63), as stated in docs/equations.md §2.7.

Waypoints w⁽⁰⁾, w⁽¹⁾, …, w⁽ᴺ⁻¹⁾ are rows (x, y, z, Ψ) in K_E [m, m, m, rad]. **Row 0 is the start
w⁽⁰⁾, not a target**: it only defines the first segment for the λ condition. The first target is
w⁽¹⁾. Use :func:`prepend_start` (or :meth:`PathTracker.from_start`) to put the vehicle's initial
pose in front of a list of targets.

With the current target w⁽ⁱ⁺¹⁾ (attribute ``index`` = i + 1), ζ the current position and Ψ the
current yaw, the tracker advances to w⁽ⁱ⁺²⁾ when

    ( ‖ζ_d⁽ⁱ⁺¹⁾ − ζ‖² < Δζ₀  OR  ‖ζ_d⁽ⁱ⁺¹⁾ − ζ‖² < λ ‖ζ_d⁽ⁱ⁺¹⁾ − ζ_d⁽ⁱ⁾‖² )  AND  |Ψ_d⁽ⁱ⁺¹⁾ − Ψ| < ΔΨ₀

Δζ₀ is in m² (E25); λ = (3/4)² means "below 75 % of the segment length". The AND is qsim's
reading of the text (docs/equations.md §0.5, §2.7).

Yaw: at construction the waypoint yaws are made continuous so that each turn goes the short way
round (350° → 10° becomes 350° → 370°); Ψ_d may leave [0, 2π). A turn of exactly π goes
counter-clockwise (+π). The yaw condition is *not* wrapped: Ψ must be the vehicle's continuous
(unwrapped) yaw in the same branch as w⁽⁰⁾, which is what the plant and the estimator report and
what the controller tracks (its yaw error is not wrapped either). Starting from the initial pose
with :func:`prepend_start` guarantees the same branch.

Last waypoint: it is tested with the same condition; when it passes, ``reached`` counts it, an
event is reported and ``done`` becomes True (and stays True). ``done`` therefore means "the final
target has been reached in the sense of (62)-(63)" (with the λ condition that can be on the final
approach, before the vehicle has settled); the final target stays the output for ever after.
"""

from __future__ import annotations

import math
import reprlib

import numpy as np

from qsim import _jit
from qsim._jit import kernel
from qsim.kinematics import wrap_angle

__all__ = ["PathTracker", "prepend_start", "unwrap_yaw", "switch"]


def unwrap_yaw(yaws) -> list[float]:
    """Continuous yaw sequence: each step is replaced by its short-way equivalent in (−π, π].

    Each value is moved by a whole number of turns only, so values that need no move stay exact.
    """
    out: list[float] = []
    for psi in yaws:
        psi = float(psi)
        if out:
            # the step short way round in (−π, π] (−wrap(−x): wrap_angle's [−π, π) turned over, so that a turn
            # of exactly π goes counter-clockwise, +π)
            turns = round((out[-1] - wrap_angle(out[-1] - psi) - psi) / (2.0 * math.pi))
            psi += turns * 2.0 * math.pi
        out.append(psi)
    return out


def _as_waypoints(waypoints) -> np.ndarray:
    try:
        arr = np.array(waypoints, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"waypoints: expected an (N, 4) array of numbers (x, y, z, psi), got {reprlib.repr(waypoints)}"
        ) from None
    if arr.ndim != 2 or arr.shape[1] != 4 or arr.shape[0] < 2:
        raise ValueError(
            f"waypoints: expected shape (N, 4) with N >= 2 (start w(0) and at least one target), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        row, col = bad
        raise ValueError(f"waypoints: expected finite numbers, got {arr[row, col]} at row {row}, column {col}")
    return arr


def prepend_start(position, yaw: float, targets) -> np.ndarray:
    """Waypoint array (N+1, 4) with the start pose (position (3,) [m], yaw [rad]) as row 0.

    ``targets`` is an (N, 4) array of (x, y, z, Ψ) with N >= 1.
    """
    start = [float(v) for v in position]
    if len(start) != 3:
        raise ValueError(f"prepend_start: position expected 3 numbers [m], got {position!r}")
    tgt = np.array(targets, dtype=float)
    if tgt.ndim == 1 and tgt.shape == (4,):
        tgt = tgt[None, :]
    if tgt.ndim != 2 or tgt.shape[1] != 4 or tgt.shape[0] < 1:
        raise ValueError(f"waypoints: expected targets of shape (N, 4) with N >= 1, got {tgt.shape}")
    return np.vstack([np.array(start + [float(yaw)]), tgt])


def _positive(name: str, value, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"PathTracker: {name} expected a positive finite number [{unit}], got {value!r}")
    return float(value)


class PathTracker:
    """Selects the current target waypoint by eq. (62)-(63).

    Args:
        waypoints: (N, 4) array-like of (x, y, z, Ψ) [m, m, m, rad], N >= 2; row 0 is the start.
        dzeta0: Δζ₀, the proximity threshold on the *squared* distance [m²] (default (0.1 m)²).
        dpsi0: ΔΨ₀, the yaw threshold [rad] (default 0.1).
        lam: λ, the fraction of the squared segment length (0 <= λ < 1; default (3/4)²; 0 disables
            the λ condition).
        shortest_turn: make the yaws continuous the short way round (default). With False the yaws
            are used as given, so a caller can ask for the long way (e.g. 0 → 4 rad).

    Attributes:
        waypoints: (N, 4) float array, yaw column continuous (read-only).
        index: row of the current target (starts at 1).
        reached: number of targets that have passed the switching condition (the last one included).
        done: True once the last target has passed the condition.
        event: index of the waypoint reached during the latest :meth:`update`, else None. The caller
            stamps it with its own clock.
        dist_sq, yaw_error: ‖ζ_d − ζ‖² [m²] and Ψ_d − Ψ [rad] for the target tested in the latest update.
    """

    def __init__(self, waypoints, *, dzeta0: float = 0.1**2, dpsi0: float = 0.1, lam: float = (3 / 4) ** 2,
                 shortest_turn: bool = True) -> None:
        arr = _as_waypoints(waypoints)
        if shortest_turn:
            arr[:, 3] = unwrap_yaw(arr[:, 3])
        arr.setflags(write=False)
        self.waypoints = arr
        self.dzeta0 = _positive("dzeta0", dzeta0, "m^2")
        self.dpsi0 = _positive("dpsi0", dpsi0, "rad")
        if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not 0.0 <= lam < 1.0:
            raise ValueError(f"PathTracker: lam expected a number in [0, 1), got {lam!r}")
        self.lam = float(lam)
        self._w = tuple(tuple(float(v) for v in row) for row in arr)
        # what switch() reads: the waypoints, λ ‖ζ_d⁽ⁱ⁺¹⁾ − ζ_d⁽ⁱ⁾‖² for target i+1 (entry 0 unused), the thresholds;
        # its state (index, reached, done, event, dist_sq, yaw_error) lives in one array, so a compiled loop
        # (qsim._fly) runs the same switch
        self._wa = np.ascontiguousarray(arr, dtype=np.float64)
        w = self._w
        self._lam_arr = np.array([0.0] + [self.lam * sum((a - b) ** 2 for a, b in zip(w[k][:3], w[k - 1][:3]))
                                          for k in range(1, len(w))], dtype=np.float64)
        self._st = np.zeros(6)
        self._switch = switch if _jit.jit_disabled() else _jit.entry(switch, switch_signature())
        self.reset()

    @classmethod
    def from_start(cls, position, yaw: float, targets, **kwargs) -> "PathTracker":
        """Tracker whose start w⁽⁰⁾ is the given pose and whose targets are ``targets`` (N, 4)."""
        return cls(prepend_start(position, yaw, targets), **kwargs)

    def reset(self) -> None:
        """Back to the first target w⁽¹⁾."""
        self._st[:] = (1.0, 0.0, 0.0, -1.0, math.inf, math.inf)

    index = property(lambda self: int(self._st[0]), doc="Row of the current target (starts at 1).")
    reached = property(lambda self: int(self._st[1]), doc="Targets that have passed the switching condition.")
    done = property(lambda self: bool(self._st[2]), doc="True once the last target has passed the condition.")
    dist_sq = property(lambda self: float(self._st[4]), doc="‖ζ_d − ζ‖² [m²] of the latest update's target.")
    yaw_error = property(lambda self: float(self._st[5]), doc="Ψ_d − Ψ [rad] of the latest update's target.")

    @property
    def event(self) -> int | None:
        """The waypoint reached during the latest :meth:`update`, else None."""
        e = self._st[3]
        return None if e < 0 else int(e)

    def switch_args(self) -> tuple | None:
        """What :func:`switch` takes besides the position and yaw (a compiled loop calls it itself, ``qsim._fly``):
        the waypoints, the λ terms, Δζ₀, ΔΨ₀ and the state array (updated in place); None when a subclass
        overrides :meth:`update` (the switch is then not what it flies)."""
        if type(self).update is not PathTracker.update:
            return None
        return self._wa, self._lam_arr, self.dzeta0, self.dpsi0, self._st

    @property
    def target(self) -> tuple[float, float, float, float]:
        """The current target (x, y, z, Ψ)."""
        return self._w[self.index]

    def update(self, position, yaw: float) -> tuple[float, float, float, float]:
        """Test the switching condition for the current target, advance by at most one waypoint,
        and return the (possibly new) current target (x, y, z, Ψ) (:func:`switch`).

        ``position``: ζ in K_E [m] (3 floats); ``yaw``: continuous Ψ [rad].
        """
        return self._w[self._switch(self._wa, self._lam_arr, self.dzeta0, self.dpsi0, self._st, position[0],
                                    position[1], position[2], yaw)]


@kernel
def switch(w, lam_seg, dzeta0, dpsi0, st, px, py, pz, yaw):
    """Eq. (62)-(63) for the current target: ``st`` = (index, reached, done, event, dist_sq, yaw_error) is updated
    (event −1: none) and the row of the (possibly new) current target is returned. ``w``: the waypoints (N, 4),
    ``lam_seg[i]`` = λ ‖ζ_d⁽ⁱ⁾ − ζ_d⁽ⁱ⁻¹⁾‖²."""
    st[3] = -1.0
    i = int(st[0])
    ex, ey, ez = w[i, 0] - px, w[i, 1] - py, w[i, 2] - pz
    d2 = ex * ex + ey * ey + ez * ez
    epsi = w[i, 3] - yaw
    st[4], st[5] = d2, epsi
    if st[2] != 0.0:
        return i
    if (d2 < dzeta0 or d2 < lam_seg[i]) and abs(epsi) < dpsi0:  # eq. (62) AND (63)
        st[1] += 1.0
        st[3] = float(i)
        if i + 1 < w.shape[0]:
            st[0] = float(i + 1)
            return i + 1
        st[2] = 1.0
    return i


def switch_signature() -> tuple:
    """The argument types of :func:`switch` (for ``qsim._jit.entry``)."""
    from numba import types

    f = types.float64
    return (types.float64[:, ::1], types.float64[::1], f, f, types.float64[::1], f, f, f, f)
