"""Flat-output trajectories: position and its derivatives up to snap, yaw and its first two derivatives, at time t.

A trajectory is a second implementation of the guidance block (the first is the paper's path tracker (62)-(63)
with the smoothing filter W(s) of eq. (64)): the reference is a known function of time, so every derivative the
controller can use is exact, including the jerk ξ⃛_d and the snap ξ⁗_d that the filter does not give (the SE(3)
controller builds its desired body rate Ω_c from the jerk, see :mod:`qsim.control.se3`).

Three kinds, each with ``sample(t) -> FlatOutput`` (t [s] from the start of the run; after the end the
trajectory holds its end pose with zero derivatives):

``MinSnap``: minimum snap through waypoints (D. Mellinger, V. Kumar, "Minimum snap trajectory generation and
    control for quadrotors", ICRA 2011, §IV). Per axis (x, y, z and Ψ) and segment i (duration T_i) a degree-7
    polynomial p_i(τ) = Σ_j c_ij τʲ in the normalised time τ = (t − t_i)/T_i ∈ [0, 1]; the coefficients minimise

        J = Σ_i ∫₀^{T_i} (d⁴p_i/dt⁴)² dt = Σ_i T_i⁻⁷ cᵢᵀ Q cᵢ,   Q_jl = j!/(j−4)! · l!/(l−4)! / (j + l − 7)  (j, l ≥ 4)

    subject to the equality constraints A c = b: p_i(0) = w_i, p_i(1) = w_{i+1} (through every waypoint at its
    time), zero velocity, acceleration and jerk at the first and the last waypoint (rest to rest), and
    d^k p_i/dt^k (t_{i+1}) = d^k p_{i+1}/dt^k (t_{i+1}) for k = 1..4 at every interior waypoint (continuity up to
    snap). An equality-constrained QP, solved in closed form: the KKT system [[2H, Aᵀ], [A, 0]] [c; λ] = [0; b]
    (H block-diagonal T_i⁻⁷ Q), one ``numpy.linalg.solve`` for the four axes (same matrix). The optimum is then
    smooth to order 6 at the interior waypoints (the Euler–Lagrange condition d⁸p/dt⁸ = 0 with free derivatives:
    continuity of orders 5 and 6 follows, it is not imposed; ``tests/unit/test_trajectory.py`` checks it).
    With two waypoints the solution is the rest-to-rest polynomial x₀ + Δ(35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷).
    Time allocation: the given segment durations, or T_i = max(L_i / v̄, T_MIN_S) with L_i the segment's length
    [m] and v̄ the mean speed [m/s] (key ``speed``; a rest-to-rest segment peaks at 35/16 v̄).

``Circle``: radius r, speed v (ω = v/r, centripetal acceleration v²/r), in the horizontal plane through the
    start, counter-clockwise seen from above: ξ(θ) = ξ₀ + r (cos θ − 1, sin θ, 0), starting at ξ₀ heading +y.

``Lissajous``: the figure-eight ξ(θ) = ξ₀ + (A sin θ, B sin 2θ, 0), one lap θ ∈ [0, 2π] per ``period`` T
    (ω = 2π/T), through the start at θ = 0 (peak speed ω √(A² + 4B²) there; acceleration −ω² (A sin θ, 4B sin 2θ)).

Start and end of the closed curves: the vehicle starts at rest, so the phase θ(t) ramps in and out smoothly
(a time warp): θ̇(t) = ω h(t/T_r) over the first ``ramp_s`` = T_r seconds and ω h((t_end − t)/T_r) over the last,
ω in between, with h(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷ (h(0) = 0, h(1) = 1, h′, h″, h‴ zero at both ends), so θ is
four times continuously differentiable and the position is continuous up to snap everywhere; the curve starts at
the start position with zero velocity, acceleration, jerk and snap. The ramps cover ω T_r / 2 of phase each, so
``laps`` laps (θ_end = 2π·laps) end at t_end = θ_end/ω + T_r, where the trajectory holds. Chain rule, with cₖ =
dᵏξ/dθᵏ and θₖ = dᵏθ/dtᵏ:

    ξ̇ = c₁θ₁,  ξ̈ = c₂θ₁² + c₁θ₂,  ξ⃛ = c₃θ₁³ + 3c₂θ₁θ₂ + c₁θ₃,  ξ⁗ = c₄θ₁⁴ + 6c₃θ₁²θ₂ + c₂(3θ₂² + 4θ₁θ₃) + c₁θ₄

Yaw: ``constant`` (the start yaw Ψ₀), ``waypoints`` (min snap: the waypoints' yaws, made continuous the short
way round as the path tracker does, through the same QP) or ``tangent`` (closed curves: Ψ = Ψ₀ + α(θ) − α(0)
with α the continuous direction of dξ/dθ; the heading turns with the tangent from the start yaw and is along the
velocity when Ψ₀ = α(0), which :attr:`ClosedCurve.start_tangent` gives).

:func:`trajectory_spec` validates a scenario's ``trajectory`` table (numbers only, no numpy work);
:func:`build_trajectory` builds the trajectory of a scenario.
"""

from __future__ import annotations

import bisect
import math
from math import factorial
from numbers import Real
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from qsim.guidance.reference import Reference

__all__ = ["FlatOutput", "MinSnap", "Circle", "Lissajous", "ClosedCurve", "TrajectoryTracker", "TrajectoryReference",
           "trajectory_spec", "build_trajectory",
           "KINDS", "T_MIN_S", "smoothstep7"]

T_MIN_S = 0.5  # the shortest segment of the speed-based time allocation [s] (a pure yaw turn has length 0)
DEGREE = 7  # min snap: 2·4 − 1
ORDER = 4  # the derivative minimised (snap)


class FlatOutput(NamedTuple):
    """The flat outputs and their derivatives at one instant: ξ, ξ̇, ξ̈, ξ⃛, ξ⁗ in K_E [m, m/s, m/s², m/s³, m/s⁴]
    (3 floats each), Ψ [rad], Ψ̇ [rad/s], Ψ̈ [rad/s²]."""

    pos: tuple
    vel: tuple
    acc: tuple
    jerk: tuple
    snap: tuple
    yaw: float
    yaw_rate: float
    yaw_acc: float


_ZERO3 = (0.0, 0.0, 0.0)


def _held(pos, yaw) -> FlatOutput:
    return FlatOutput(tuple(pos), _ZERO3, _ZERO3, _ZERO3, _ZERO3, float(yaw), 0.0, 0.0)


# --------------------------------------------------------------------------------------------------- min snap

def _derivative_row(k: int, tau: float) -> np.ndarray:
    """d^k/dτ^k of (1, τ, …, τ⁷) at τ: the row j!/(j−k)! τ^(j−k) (0 for j < k)."""
    row = np.zeros(DEGREE + 1)
    for j in range(k, DEGREE + 1):
        row[j] = factorial(j) / factorial(j - k) * tau ** (j - k)
    return row


def _snap_cost() -> np.ndarray:
    """Q with ∫₀¹ (d⁴p/dτ⁴)² dτ = cᵀ Q c for p(τ) = Σ c_j τʲ of degree 7."""
    Q = np.zeros((DEGREE + 1, DEGREE + 1))
    for j in range(ORDER, DEGREE + 1):
        for m in range(ORDER, DEGREE + 1):
            Q[j, m] = (factorial(j) / factorial(j - ORDER) * factorial(m) / factorial(m - ORDER)
                       / (j + m - 2 * ORDER + 1))
    return Q


def solve_min_snap(points: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Coefficients c (segments, 8, axes) in normalised time of the min-snap polynomials through ``points``
    (waypoints, axes) at the knots (0, T₀, T₀ + T₁, …) for segment durations ``times`` (see the module docstring:
    the KKT system of the equality-constrained QP)."""
    n, N = len(times), DEGREE + 1
    axes = points.shape[1]
    T = np.asarray(times, float)
    scale = float(np.mean(T))  # J and the continuity rows scaled by powers of the mean duration (conditioning)
    s = T / scale
    Q = _snap_cost()
    H = np.zeros((n * N, n * N))
    for i in range(n):
        H[i * N:(i + 1) * N, i * N:(i + 1) * N] = Q / s[i] ** (2 * ORDER - 1)  # T_i⁻⁷ Q · scale⁷
    rows, rhs = [], []

    def constraint(entries, value):
        a = np.zeros(n * N)
        for i, row in entries:
            a[i * N:(i + 1) * N] += row
        rows.append(a)
        rhs.append(value)

    zero = np.zeros(axes)
    for i in range(n):  # through the waypoints at their times
        constraint([(i, _derivative_row(0, 0.0))], points[i])
        constraint([(i, _derivative_row(0, 1.0))], points[i + 1])
    for k in range(1, ORDER):  # at rest at both ends: velocity, acceleration, jerk
        constraint([(0, _derivative_row(k, 0.0))], zero)
        constraint([(n - 1, _derivative_row(k, 1.0))], zero)
    for i in range(n - 1):  # continuity of the t-derivatives 1..4 at the interior waypoints (·scale^k)
        for k in range(1, ORDER + 1):
            constraint([(i, _derivative_row(k, 1.0) / s[i] ** k), (i + 1, -_derivative_row(k, 0.0) / s[i + 1] ** k)],
                       zero)
    A, b = np.array(rows), np.array(rhs)
    m = len(A)
    K = np.zeros((n * N + m, n * N + m))
    K[:n * N, :n * N] = 2.0 * H
    K[:n * N, n * N:] = A.T
    K[n * N:, :n * N] = A
    sol = np.linalg.solve(K, np.vstack([np.zeros((n * N, axes)), b]))
    return sol[:n * N].reshape(n, N, axes)


class MinSnap:
    """Minimum-snap trajectory through ``points`` (rows (x, y, z, Ψ), row 0 the start) with segment durations
    ``times`` [s] (one per segment, positive), at rest at both ends (module docstring).

    Attributes:
        points: (m, 4) waypoints (read-only); knots: (m,) the times [s] the trajectory passes them (knots[0] = 0);
        coeffs: (m − 1, 8, 4) the QP's solution in normalised time; duration: knots[−1] [s].
    """

    def __init__(self, points, times) -> None:
        P = np.array(points, dtype=float)
        T = np.array(times, dtype=float).ravel()
        if P.ndim != 2 or P.shape[1] != 4 or len(P) < 2 or len(T) != len(P) - 1 or not np.all(T > 0):
            raise ValueError(f"MinSnap: expected (m >= 2, 4) points and m - 1 positive durations, got {P.shape} "
                             f"points and {len(T)} durations")
        self.points, self.times = P, T
        self.knots = np.concatenate(([0.0], np.cumsum(T)))
        self.duration = float(self.knots[-1])
        self.coeffs = solve_min_snap(P, T)
        # per segment the coefficients of τʲ of d^k/dt^k (k = 0..4), for Horner: D[i, j, k, axis]
        n = len(T)
        D = np.zeros((n, DEGREE + 1, ORDER + 1, 4))
        for i in range(n):
            for k in range(ORDER + 1):
                for j in range(k, DEGREE + 1):
                    D[i, j - k, k] = self.coeffs[i, j] * (factorial(j) / factorial(j - k)) / T[i] ** k
        self._D = D
        self._knots = self.knots.tolist()
        for a in (self.points, self.times, self.knots, self.coeffs):
            a.setflags(write=False)
        self._end = _held(P[-1, :3], P[-1, 3])

    @classmethod
    def at_speed(cls, points, speed: float) -> "MinSnap":
        """Durations T_i = max(L_i / speed, T_MIN_S), L_i the length of segment i [m], speed the mean [m/s]."""
        P = np.array(points, dtype=float)
        L = np.linalg.norm(np.diff(P[:, :3], axis=0), axis=1)
        return cls(P, np.maximum(L / float(speed), T_MIN_S))

    def segment_derivatives(self, i: int, tau: float) -> np.ndarray:
        """(5, 4): d^k/dt^k (k = 0..4) of the four axes of segment i at normalised time τ (Horner in τ)."""
        D = self._D[i]
        r = D[DEGREE].copy()
        for j in range(DEGREE - 1, -1, -1):
            r *= tau
            r += D[j]
        return r

    def sample(self, t: float) -> FlatOutput:
        if t >= self.duration:
            return self._end
        t = max(t, 0.0)
        i = min(bisect.bisect_right(self._knots, t) - 1, len(self.times) - 1)
        r = self.segment_derivatives(i, (t - self._knots[i]) / self.times[i]).tolist()
        return FlatOutput(tuple(r[0][:3]), tuple(r[1][:3]), tuple(r[2][:3]), tuple(r[3][:3]), tuple(r[4][:3]),
                          r[0][3], r[1][3], r[2][3])


# --------------------------------------------------------------------------------------------------- closed curves

def smoothstep7(tau: float) -> tuple[float, float, float, float]:
    """h(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷ and h′, h″, h‴ (τ ∈ [0, 1]; h‴ vanishes at both ends)."""
    t2 = tau * tau
    t3 = t2 * tau
    h = t3 * tau * (35.0 + tau * (-84.0 + tau * (70.0 - 20.0 * tau)))
    h1 = t3 * (140.0 + tau * (-420.0 + tau * (420.0 - 140.0 * tau)))
    h2 = t2 * (420.0 + tau * (-1680.0 + tau * (2100.0 - 840.0 * tau)))
    h3 = tau * (840.0 + tau * (-5040.0 + tau * (8400.0 - 4200.0 * tau)))
    return h, h1, h2, h3


def _smoothstep7_integral(tau: float) -> float:
    """H(τ) = ∫₀^τ h = 7τ⁵ − 14τ⁶ + 10τ⁷ − 2.5τ⁸ (H(1) = 1/2)."""
    return tau ** 5 * (7.0 + tau * (-14.0 + tau * (10.0 - 2.5 * tau)))


class ClosedCurve:
    """A curve ξ(θ) = ξ₀ + c(θ) flown at the phase rate ω with smooth ramps (module docstring). Subclasses give
    :meth:`shape` (c and its first four θ-derivatives) and :meth:`tangent_angle` (the continuous α(θ))."""

    def __init__(self, start, yaw0: float, omega: float, laps: float, ramp_s: float, yaw: str = "constant") -> None:
        self.start = tuple(float(v) for v in start)
        self.yaw0 = float(yaw0)
        self.omega, self.laps, self.ramp_s = float(omega), float(laps), float(ramp_s)
        self.yaw_mode = yaw
        self.theta_end = 2.0 * math.pi * self.laps
        if not self.ramp_s * self.omega <= self.theta_end * (1 + 1e-12):
            raise ValueError(f"trajectory.ramp_s: expected at most the time of {self.laps:g} laps "
                             f"({self.theta_end / self.omega:g} s), got {self.ramp_s!r}")
        self.duration = self.theta_end / self.omega + self.ramp_s  # t_end [s]
        self.start_tangent = self.tangent_angle(0.0)
        self._end = self._at_phase((self.theta_end, 0.0, 0.0, 0.0, 0.0))

    # the shape
    def shape(self, th: float):
        """(c, c′, c″, c‴, c⁗) at θ, 3-tuples [m, m/rad, …]."""
        raise NotImplementedError

    def tangent_angle(self, th: float) -> float:
        """α(θ), the direction of c′(θ) in the horizontal plane, continuous in θ [rad]."""
        raise NotImplementedError

    def phase(self, t: float) -> tuple[float, float, float, float, float]:
        """(θ, θ̇, θ̈, θ⃛, θ⁗) at t: the ramp in, ω, the ramp out, then held at θ_end."""
        w, Tr = self.omega, self.ramp_s
        if t <= 0.0:
            return (0.0, 0.0, 0.0, 0.0, 0.0)
        if t >= self.duration:
            return (self.theta_end, 0.0, 0.0, 0.0, 0.0)
        if t < Tr:
            tau = t / Tr
            h, h1, h2, h3 = smoothstep7(tau)
            return (w * Tr * _smoothstep7_integral(tau), w * h, w * h1 / Tr, w * h2 / Tr ** 2, w * h3 / Tr ** 3)
        if t > self.duration - Tr:
            sg = (self.duration - t) / Tr
            h, h1, h2, h3 = smoothstep7(sg)
            return (self.theta_end - w * Tr * _smoothstep7_integral(sg), w * h, -w * h1 / Tr, w * h2 / Tr ** 2,
                    -w * h3 / Tr ** 3)
        return (0.5 * w * Tr + w * (t - Tr), w, 0.0, 0.0, 0.0)

    def _at_phase(self, ph) -> FlatOutput:
        th, t1, t2, t3, t4 = ph
        c0, c1, c2, c3, c4 = self.shape(th)
        p0 = self.start
        pos = tuple(p0[i] + c0[i] for i in range(3))
        vel = tuple(c1[i] * t1 for i in range(3))
        acc = tuple(c2[i] * t1 * t1 + c1[i] * t2 for i in range(3))
        jerk = tuple(c3[i] * t1 ** 3 + 3.0 * c2[i] * t1 * t2 + c1[i] * t3 for i in range(3))
        snap = tuple(c4[i] * t1 ** 4 + 6.0 * c3[i] * t1 * t1 * t2 + c2[i] * (3.0 * t2 * t2 + 4.0 * t1 * t3)
                     + c1[i] * t4 for i in range(3))
        if self.yaw_mode != "tangent":
            return FlatOutput(pos, vel, acc, jerk, snap, self.yaw0, 0.0, 0.0)
        # Ψ = Ψ₀ + α(θ) − α(0); dα/dθ = g = (c′ × c″)_z / |c′|², g′ = ((c′ × c‴)_z |c′|² − (c′ × c″)_z 2 c′·c″) / |c′|⁴
        n = c1[0] * c2[1] - c1[1] * c2[0]
        d = c1[0] * c1[0] + c1[1] * c1[1]
        dn = c1[0] * c3[1] - c1[1] * c3[0]
        dd = 2.0 * (c1[0] * c2[0] + c1[1] * c2[1])
        g = n / d
        g1 = (dn * d - n * dd) / (d * d)
        yaw = self.yaw0 + (self.tangent_angle(th) - self.start_tangent)  # exactly Ψ₀ at θ = 0
        return FlatOutput(pos, vel, acc, jerk, snap, yaw, g * t1, g1 * t1 * t1 + g * t2)

    def sample(self, t: float) -> FlatOutput:
        if t >= self.duration:
            return self._end
        return self._at_phase(self.phase(t))


class Circle(ClosedCurve):
    """ξ(θ) = ξ₀ + r (cos θ − 1, sin θ, 0) at speed v = ω r (after the ramp in): centripetal acceleration v²/r."""

    def __init__(self, start, yaw0: float, radius: float, speed: float, laps: float = 1.0, ramp_s: float = 2.0,
                 yaw: str = "constant") -> None:
        self.radius, self.speed = float(radius), float(speed)
        super().__init__(start, yaw0, self.speed / self.radius, laps, ramp_s, yaw)

    def shape(self, th):
        r, c, s = self.radius, math.cos(th), math.sin(th)
        return ((r * (c - 1.0), r * s, 0.0), (-r * s, r * c, 0.0), (-r * c, -r * s, 0.0), (r * s, -r * c, 0.0),
                (r * c, r * s, 0.0))

    def tangent_angle(self, th):
        return th + 0.5 * math.pi


class Lissajous(ClosedCurve):
    """The figure-eight ξ(θ) = ξ₀ + (A sin θ, B sin 2θ, 0), one lap per ``period`` [s] (after the ramp in)."""

    def __init__(self, start, yaw0: float, amplitude, period: float, laps: float = 1.0, ramp_s: float = 2.0,
                 yaw: str = "constant") -> None:
        self.amplitude = (float(amplitude[0]), float(amplitude[1]))
        self.period = float(period)
        super().__init__(start, yaw0, 2.0 * math.pi / self.period, laps, ramp_s, yaw)

    def shape(self, th):
        A, B = self.amplitude
        s1, c1, s2, c2 = math.sin(th), math.cos(th), math.sin(2.0 * th), math.cos(2.0 * th)
        return ((A * s1, B * s2, 0.0), (A * c1, 2.0 * B * c2, 0.0), (-A * s1, -4.0 * B * s2, 0.0),
                (-A * c1, -8.0 * B * c2, 0.0), (A * s1, 16.0 * B * s2, 0.0))

    def tangent_angle(self, th):
        """α of c′ = (A cos θ, 2B cos 2θ): where cos θ < 0 the opposite direction's angle − π, which joins the
        branch of cos θ ≥ 0 continuously at θ = π/2 and 3π/2 (c′ never vanishes; the net turn per lap is 0)."""
        A, B = self.amplitude
        x, y = A * math.cos(th), 2.0 * B * math.cos(2.0 * th)
        return math.atan2(y, x) if x >= 0.0 else math.atan2(-y, -x) - math.pi


# --------------------------------------------------------------------------------------------------- scenario key

KINDS = {
    # kind: {key: default}; "kind" itself is always allowed
    "minsnap": {"speed": 1.0, "segment_times": None, "yaw": "waypoints"},
    "circle": {"radius": 1.0, "speed": 1.0, "laps": 1.0, "ramp_s": 2.0, "yaw": "constant"},
    "lissajous": {"amplitude": (1.0, 0.5), "period": 8.0, "laps": 1.0, "ramp_s": 2.0, "yaw": "constant"},
}
_YAWS = {"minsnap": ("waypoints", "constant"), "circle": ("constant", "tangent"), "lissajous": ("constant", "tangent")}
_UNITS = {"speed": "m/s", "radius": "m", "laps": "-", "ramp_s": "s", "period": "s"}


def _real(v) -> bool:
    return isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(float(v))


def _positive(key: str, v) -> float:
    if not _real(v) or not v > 0:
        raise ValueError(f"trajectory.{key}: expected a positive number [{_UNITS.get(key, '-')}], got {v!r}")
    return float(v)


def _positives(key: str, v, n: int | None, unit: str) -> tuple[float, ...]:
    what = f"{n} positive numbers" if n is not None else "a list of positive numbers"
    if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, Sequence) or not all(_real(a) and a > 0 for a in v) \
            or (n is not None and len(v) != n) or not v:
        raise ValueError(f"trajectory.{key}: expected {what} [{unit}], got {v!r}")
    return tuple(float(a) for a in v)


def trajectory_spec(table, n_waypoints: int) -> dict:
    """The validated ``trajectory`` table of a scenario with ``n_waypoints`` waypoints: ``kind`` and every key of
    that kind (defaults filled in), numbers as floats; one-line ``ValueError`` naming ``trajectory.KEY``."""
    if not isinstance(table, Mapping):
        raise ValueError(f"trajectory: expected a table with a kind ({', '.join(KINDS)}) or none, got {table!r}")
    kind = table.get("kind")
    if kind not in KINDS:
        raise ValueError(f"trajectory.kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    allowed = KINDS[kind]
    for key in table:
        if key != "kind" and key not in allowed:
            raise ValueError(f"trajectory: unknown key {key!r} for kind {kind!r}, expected one of "
                             f"kind, {', '.join(allowed)}")
    out = {"kind": kind, **allowed, **{k: v for k, v in table.items() if k != "kind"}}
    for key in ("speed", "radius", "laps", "ramp_s", "period"):
        if key in allowed:
            out[key] = _positive(key, out[key])
    if "amplitude" in allowed:
        out["amplitude"] = _positives("amplitude", out["amplitude"], 2, "m")
    if kind == "minsnap" and out["segment_times"] is not None:
        out["segment_times"] = _positives("segment_times", out["segment_times"], n_waypoints, "s")
        if "speed" in table:
            raise ValueError(f"trajectory.segment_times: expected either speed or segment_times, got both "
                             f"(speed = {table['speed']!r})")
    if out["yaw"] not in _YAWS[kind]:
        raise ValueError(f"trajectory.yaw: expected one of {', '.join(_YAWS[kind])} for kind {kind!r}, "
                         f"got {out['yaw']!r}")
    if kind != "minsnap" and out["ramp_s"] * _omega(out) > 2.0 * math.pi * out["laps"] * (1 + 1e-12):
        raise ValueError(f"trajectory.ramp_s: expected at most the time of {out['laps']:g} laps "
                         f"({out['laps'] * 2.0 * math.pi / _omega(out):g} s), got {out['ramp_s']!r}")
    return out


def _omega(spec: dict) -> float:
    return spec["speed"] / spec["radius"] if spec["kind"] == "circle" else 2.0 * math.pi / spec["period"]


def build_trajectory(spec: dict, start, yaw0: float, waypoints=()):
    """The trajectory of a validated spec (:func:`trajectory_spec`) from the start pose (position (3,) [m],
    yaw [rad]); ``waypoints``: the scenario's targets (x, y, z, Ψ) (min snap only). Returns ``(trajectory,
    points)`` with ``points`` the (m, 4) poses the trajectory passes, row 0 the start: the waypoints (min snap,
    yaw continuous) or (start, end) for the closed curves."""
    from qsim.guidance.path_tracker import prepend_start, unwrap_yaw

    kind = spec["kind"]
    if kind == "minsnap":
        P = prepend_start(start, yaw0, waypoints)
        P[:, 3] = unwrap_yaw(P[:, 3]) if spec["yaw"] == "waypoints" else float(yaw0)
        traj = (MinSnap(P, spec["segment_times"]) if spec["segment_times"] is not None
                else MinSnap.at_speed(P, spec["speed"]))
        return traj, traj.points
    common = dict(laps=spec["laps"], ramp_s=spec["ramp_s"], yaw=spec["yaw"])
    if kind == "circle":
        traj = Circle(start, yaw0, spec["radius"], spec["speed"], **common)
    else:
        traj = Lissajous(start, yaw0, spec["amplitude"], spec["period"], **common)
    end = traj.sample(traj.duration)
    points = np.array([[*traj.start, traj.yaw0], [*end.pos, end.yaw]])
    points.setflags(write=False)
    return traj, points


# --------------------------------------------------------------------------------------------------- guidance block

class TrajectoryTracker:
    """The tracker side of a trajectory in the loop (the interface of :class:`~qsim.guidance.PathTracker`):
    :meth:`update` returns the trajectory's pose (x, y, z, Ψ) at t_k = k T_s for the k-th call (k = 0, 1, …),
    whatever the vehicle's state; it is the series' ``target``.

    Attributes:
        waypoints: (m, 4) the poses the trajectory passes, row 0 the start (min snap: the waypoints; closed
            curves: start and end); ``knots``: (m,) the times [s] it passes them.
        reached: rows 1.. whose time has come (the reference has passed them; closed curves: 1 at the end).
        event: the row passed during the latest :meth:`update`, else None. ``done``: every row passed.
    """

    def __init__(self, traj, points, Ts: float) -> None:
        self.trajectory, self.Ts = traj, float(Ts)
        self.waypoints = points
        self.knots = (np.asarray(traj.knots, float) if hasattr(traj, "knots")
                      else np.array([0.0, traj.duration]))
        self._knots = self.knots.tolist()
        self.reset()

    def reset(self) -> None:
        self.k = 0
        self.reached = 0
        self.done = False
        self.event: int | None = None

    def update(self, position, yaw: float) -> tuple[float, float, float, float]:
        """The pose at t_k (``position`` [m] and ``yaw`` [rad] are not used: the reference is a function of time)."""
        t = self.k * self.Ts
        self.k += 1
        self.event = None
        nxt = self.reached + 1
        if nxt < len(self._knots) and t >= self._knots[nxt] - 1e-9 * self.Ts:
            self.reached = nxt
            self.event = nxt
            self.done = nxt == len(self._knots) - 1
        s = self.trajectory.sample(t)
        return (s.pos[0], s.pos[1], s.pos[2], s.yaw)


class TrajectoryReference:
    """The reference side: :meth:`reference_step` returns the k-th call's :class:`~qsim.guidance.reference.Reference`
    at t_k = k T_s (k = 0, 1, …), with the jerk and the snap. ``impl`` is ``"trajectory"``: the loop's compiled
    fused step (which reads a :class:`~qsim.guidance.ReferenceFilter`'s state) is never used with it.

    :meth:`outputs` and :meth:`step` give the filter's interface too (the sample's (y, ẏ, ÿ) of x, y, z, Ψ; then
    the next sample), for a loop that reads a reference that way (it gets no jerk)."""

    impl = "trajectory"

    def __init__(self, traj, Ts: float) -> None:
        self.trajectory, self.Ts = traj, float(Ts)
        self.k = 0

    def load(self) -> None:
        """Nothing to compile (the interface of :meth:`ReferenceFilter.load`)."""

    def reference_step(self, target=None):
        """The reference at t_k, then k ← k + 1 (``target`` is not used)."""
        s = self.trajectory.sample(self.k * self.Ts)
        self.k += 1
        return tuple.__new__(Reference, (s.pos, s.vel, s.acc, s.yaw, s.yaw_rate, s.yaw_acc, s.jerk, s.snap))

    def outputs(self):
        s = self.trajectory.sample(self.k * self.Ts)
        return (*s.pos, s.yaw), (*s.vel, s.yaw_rate), (*s.acc, s.yaw_acc)

    def step(self, r=None) -> None:
        self.k += 1
