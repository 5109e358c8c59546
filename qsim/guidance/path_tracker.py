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

from qsim.kinematics import wrap_angle

__all__ = ["PathTracker", "prepend_start", "unwrap_yaw"]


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
        # λ ‖ζ_d⁽ⁱ⁺¹⁾ − ζ_d⁽ⁱ⁾‖² for target i+1 (entry 0 unused)
        self._lam_seg = (0.0,) + tuple(
            self.lam * sum((a - b) ** 2 for a, b in zip(self._w[k][:3], self._w[k - 1][:3]))
            for k in range(1, len(self._w))
        )
        self.reset()

    @classmethod
    def from_start(cls, position, yaw: float, targets, **kwargs) -> "PathTracker":
        """Tracker whose start w⁽⁰⁾ is the given pose and whose targets are ``targets`` (N, 4)."""
        return cls(prepend_start(position, yaw, targets), **kwargs)

    def reset(self) -> None:
        """Back to the first target w⁽¹⁾."""
        self.index = 1
        self.reached = 0
        self.done = False
        self.event: int | None = None
        self.dist_sq = math.inf
        self.yaw_error = math.inf

    @property
    def target(self) -> tuple[float, float, float, float]:
        """The current target (x, y, z, Ψ)."""
        return self._w[self.index]

    def update(self, position, yaw: float) -> tuple[float, float, float, float]:
        """Test the switching condition for the current target, advance by at most one waypoint,
        and return the (possibly new) current target (x, y, z, Ψ).

        ``position``: ζ in K_E [m] (3 floats); ``yaw``: continuous Ψ [rad].
        """
        self.event = None
        i = self.index
        xd, yd, zd, psid = self._w[i]
        ex, ey, ez = xd - position[0], yd - position[1], zd - position[2]
        d2 = ex * ex + ey * ey + ez * ez
        epsi = psid - yaw
        self.dist_sq, self.yaw_error = d2, epsi
        if self.done:
            return self._w[i]
        if (d2 < self.dzeta0 or d2 < self._lam_seg[i]) and abs(epsi) < self.dpsi0:  # eq. (62) AND (63)
            self.reached += 1
            self.event = i
            if i + 1 < len(self._w):
                self.index = i + 1
            else:
                self.done = True
        return self._w[self.index]
