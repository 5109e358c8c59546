"""EKF1: attitude η and gyro bias ω_s,b from the gyro, corrected by vision attitude (eq. (44)-(53),
EQUATIONS.md §2.6 with E18: the prediction uses R_r⁻¹(η), not R_r).

    x = (Φ, Θ, Ψ, b_x, b_y, b_z),   u = ω_m (gyro, K_S),   y = η_m (vision)
    f(x, u) = [η + T R_r⁻¹(η) A_s (u − b) ;  b]                          eq. (49)
    F = [[I + T J(η, ω̃), −T R_r⁻¹ A_s], [0, I]],   ω̃ = A_s (u − b)        eq. (50), J in §2.6
    Q = B_w R_w B_wᵀ = blkdiag(T² σ_ω R_r⁻¹R_r⁻ᵀ, T² σ_ω,b I)            (A_s is orthonormal)
    C = [I 0],  R_z = r I;  Joseph-form update; the yaw innovation is wrapped into (−π, π].

Two implementations with one interface (``x`` list of floats, ``P`` (6, 6) array, ``predict(u, T)``,
``update(y, r) -> (ν, S, NIS)``, ``snapshot()``/``restore()``):

* :class:`AttitudeEKF`: the structured filter (float32, ``impl="python"``): the prediction's equations are the
  compiled ``_kernels.ekf1_model`` the fast path runs, numpy only for the covariance;
* :class:`FilterpyAttitudeEKF` (in ``qsim.estimation.reference``, which alone imports filterpy): a
  ``filterpy.kalman.ExtendedKalmanFilter`` subclass, the reference the
  fast one is tested against (equal to ~1e-12).
"""

from __future__ import annotations

import numpy as np

from qsim.estimation import _kernels
from qsim.numerics import MATH32, MATH64

__all__ = ["AttitudeEKF", "FilterpyAttitudeEKF", "block_update", "scalars"]

# The prediction's equations (49)-(50) are ``qsim.estimation._kernels.ekf1_model`` (with ``omega_hat``), the same
# compiled functions the cascade's fast path runs; this class keeps the covariance algebra in numpy (the
# float32 path and ``impl="python"``).

# flat indices of the entries a prediction rewrites: rows 0-2 of F (EKF1), the attitude block of Q
_F1_IDX = np.array([r * 6 + c for r in range(3) for c in range(6)])
_Q1_IDX = np.array([r * 6 + c for r in range(3) for c in range(3)])


def scalars(a: np.ndarray) -> list:
    """The entries of ``a`` (flattened) as Python floats for float64 arrays (fast scalar math) and as
    numpy float32 scalars for float32 arrays, so that float32 mode stays in float32."""
    return a.ravel().tolist() if a.dtype == np.float64 else list(a.ravel())


def block_update(P: np.ndarray, x: list, i0: int, nu: tuple, r: float):
    """Kalman update for a measurement of the three states x[i0:i0+3] with R_z = r I₃ (C selects them).

    Joseph form, (I − KC) P (I − KC)ᵀ + r K Kᵀ, evaluated as A − (A Cᵀ − r K) Kᵀ with A = (I − KC) P
    (the same products, regrouped). Returns (x⁺ list, P⁺, S (3, 3), NIS = νᵀ S⁻¹ ν)."""
    i1 = i0 + 3
    a, b, c, _, d, e, _, _, f = scalars(P[i0:i1, i0:i1])
    a, d, f = a + r, d + r, f + r
    S = np.array(((a, b, c), (b, d, e), (c, e, f)), dtype=P.dtype)
    # S⁻¹ by cofactors (S is symmetric positive definite)
    A_, B_, C_ = d * f - e * e, c * e - b * f, b * e - c * d
    idet = 1.0 / (a * A_ + b * B_ + c * C_)
    D_, E_, F_ = a * f - c * c, b * c - a * e, a * d - b * b
    n0, n1, n2 = nu
    nis = (A_ * n0 * n0 + D_ * n1 * n1 + F_ * n2 * n2 + 2.0 * (B_ * n0 * n1 + C_ * n0 * n2 + E_ * n1 * n2)) * idet
    Si = np.array(((A_ * idet, B_ * idet, C_ * idet), (B_ * idet, D_ * idet, E_ * idet),
                   (C_ * idet, E_ * idet, F_ * idet)), dtype=P.dtype)
    Pc = P[:, i0:i1]
    K = Pc @ Si
    dx = scalars(K @ np.array(nu, dtype=P.dtype))
    Am = P - K @ P[i0:i1, :]
    P_new = Am - (Am[:, i0:i1] - r * K) @ K.T
    return [u + v for u, v in zip(x, dx)], P_new, S, nis


class AttitudeEKF:
    """EKF1, structured implementation.

    Args:
        As: A_s (3, 3) rotation K_S → K_H (``R_t(params.imu.rpy)``).
        q_gyro, q_bias: σ_ω [rad²/s²] and σ_ω,b [rad²/s⁴] (variances, Table 4).
        x0: initial (Φ, Θ, Ψ, b_x, b_y, b_z); P0: (6, 6) initial covariance.
    """

    dim = 6

    def __init__(self, As, q_gyro: float, q_bias: float, x0, P0, dtype=np.float64) -> None:
        dt = np.dtype(dtype)
        self._dt = dt
        self._M = MATH64 if dt == np.float64 else MATH32
        self._As = tuple(scalars(np.asarray(As, dtype=dt)))
        self._As_m = np.ascontiguousarray(As, dtype=dt)
        self.q_gyro, self.q_bias = dt.type(q_gyro), dt.type(q_bias)
        self.x = scalars(np.asarray(x0, dtype=dt))
        self.P = np.array(P0, dtype=dt)
        self._F = np.eye(6, dtype=dt)
        self._Q = np.zeros((6, 6), dtype=dt)
        self._W = np.empty((6, 6), dtype=dt)
        self._T = None

    @property
    def state(self) -> list[float]:
        """x as 6 floats (the filter's own list: do not modify)."""
        return self.x

    def predict(self, u, T: float) -> None:
        """x_k|k−1 from x_k−1|k−1 with the gyro sample u = ω_m,k−1 (3 floats, K_S) held over T [s]."""
        if self._M is MATH32:
            T = self._dt.type(T)
            u = tuple(self._dt.type(v) for v in u)
        f = self._dt.type if self._M is MATH32 else float
        phi, th, psi, b0, b1, b2 = self.x
        # the equations are the compiled functions of the fast path (one source)
        w = _kernels.omega_hat(self._As_m, f(u[0]), f(u[1]), f(u[2]), b0, b1, b2)
        M = self._M
        eta, Frows, Qa = _kernels.ekf1_model(self._As_m, phi, th, psi, M.sin(phi), M.cos(phi), M.sin(th), M.cos(th),
                                             *(f(v) for v in w), f(T), self.q_gyro)
        x_new = (f(eta[0]), f(eta[1]), f(eta[2]), b0, b1, b2)
        F, Q, P, W = self._F, self._Q, self.P, self._W
        F.reshape(-1).put(_F1_IDX, Frows)  # a view: F is C-contiguous
        if T != self._T:
            Q[3:6, 3:6] = np.eye(3, dtype=self._dt) * (T * T * self.q_bias)
            self._T = T
        Q.reshape(-1).put(_Q1_IDX, Qa)
        np.matmul(F, P, out=W)
        np.matmul(W, F.T, out=P)
        P += Q
        self.x = list(x_new)

    def update(self, y, r: float):
        """Fuse a vision attitude y = (Φ, Θ, Ψ) [rad] with R_z = r I₃ [rad²]. Returns (ν, S, NIS)."""
        x = self.x
        if self._M is MATH32:
            y, r = tuple(self._dt.type(v) for v in y), self._dt.type(r)
        nu = (y[0] - x[0], y[1] - x[1], self._M.wrap_pi(y[2] - x[2]))
        self.x, self.P, S, nis = block_update(self.P, x, 0, nu, r)
        return np.array(nu), S, nis

    def snapshot(self):
        return (list(self.x), self.P.copy())

    def restore(self, snap) -> None:
        self.x, self.P = list(snap[0]), snap[1].copy()


def __getattr__(name: str):  # the filterpy reference moved to qsim.estimation.reference (imports filterpy)
    if name == "FilterpyAttitudeEKF":
        from qsim.estimation.reference import FilterpyAttitudeEKF

        return FilterpyAttitudeEKF
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
