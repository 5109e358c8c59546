"""EKF2: velocity v (K_H), accelerometer bias a_s,b (K_S) and position ζ (K_E) from the transformed
acceleration a_t of eq. (57), corrected by vision position (eq. (54)-(61), EQUATIONS.md §2.6 with E20-E24).

    v_{k+1} = (I − T[ω̂×]) v − T A_s a_b + T a_t          (a = v̇ + ω×v, E21; −A_s a_s,n, E22)
    a_b,{k+1} = a_b
    ζ_{k+1} = ζ + T R_t(η̂) v
    y = ζ + z                                                (not T z, E24)
    F = [[I − T[ω̂×], −T A_s, 0], [0, I, 0], [T R_t, 0, I]],  Q = blkdiag(T² σ_a I, T² σ_a,b I, T² σ_v I)

Given ω̂ and R_t(η̂) from EKF1 this is a linear time-varying Kalman filter. EKF1's error does reach EKF2
through the gravity term of (57): a_t − a ≈ −J_g δη with J_g = ∂(R_t(η)ᵀG)/∂η, an input error of about
g·0.1° ≈ 0.02 m/s², twice the accelerometer noise, and correlated over EKF1's error time τ (0.87 s).
With ``coupling_tau_s`` set, Q's velocity block gains κ T² J_g Σ_η J_gᵀ, κ = (1+ρ)/(1−ρ), ρ = e^(−T/τ):
the white noise whose sum over many steps has the variance of the sum of that first-order Gauss-Markov
error. Without it (the paper's EKF2) the filter is overconfident by orders of magnitude in NEES.

:class:`PositionEKF` is the structured filter (float32, ``impl="python"``): its prediction's equations are the
compiled ``_kernels.ekf2_model`` of the fast path, numpy only for the covariance; :class:`FilterpyPositionEKF`
is the ``filterpy.kalman.ExtendedKalmanFilter`` reference with the same interface (see attitude.py).
"""

from __future__ import annotations

import numpy as np

from qsim.estimation import _kernels
from qsim.estimation.attitude import block_update, scalars
from qsim.numerics import MATH64

__all__ = ["PositionEKF", "FilterpyPositionEKF", "coupling_block"]


def coupling_block(eta, P_eta, g: float, T: float, tau: float, M=MATH64):
    """κ T² J_g Σ_η J_gᵀ as a (3, 3) nested tuple: EKF1's attitude covariance as EKF2 velocity process
    noise (module doc): the compiled ``_kernels.coupling_block`` of the fast path. ``eta``: η̂ (Φ, Θ, ...);
    ``P_eta``: EKF1's covariance, its (0:2, 0:2) block is used [rad²] (yaw does not enter R_tᵀG)."""
    from qsim.estimation import _kernels

    f = np.float32 if M is not MATH64 else float
    phi, th = f(eta[0]), f(eta[1])
    P = np.ascontiguousarray(P_eta[0:2, 0:2], dtype=np.float32 if M is not MATH64 else np.float64)
    m00, m01, m02, m11, m12, m22 = (f(v) for v in _kernels.coupling_block(
        P, f(g), M.sin(phi), M.cos(phi), M.sin(th), M.cos(th), f(T), M.exp(-f(T) / f(tau))))
    return ((m00, m01, m02), (m01, m11, m12), (m02, m12, m22))


# flat indices (9x9, row-major) of the entries a prediction rewrites
_F2_IDX = np.array([r * 9 + c for r in (0, 1, 2, 6, 7, 8) for c in range(3)])
_Q2_IDX = np.array([r * 9 + c for r in range(3) for c in range(3)])


class PositionEKF:
    """EKF2, structured implementation.

    Args:
        As: A_s (3, 3).  q_acc, q_bias, q_pos: σ_a [m²/s⁴], σ_a,b [m²/s⁶], σ_v [m²/s²] (Table 4 variances).
        x0: (v (3, K_H), a_b (3), ζ (3)); P0: (9, 9).
    """

    dim = 9

    def __init__(self, As, q_acc: float, q_bias: float, q_pos: float, x0, P0, dtype=np.float64) -> None:
        dt = np.dtype(dtype)
        self._dt = dt
        self._f32 = dt != np.float64
        self._As = np.asarray(As, dtype=dt)
        self.q = tuple(dt.type(v) for v in (q_acc, q_bias, q_pos))
        self.x = scalars(np.asarray(x0, dtype=dt))
        self.P = np.array(P0, dtype=dt)
        self._F = np.eye(9, dtype=dt)
        self._Q0 = np.zeros((9, 9), dtype=dt)
        self._Q = np.zeros((9, 9), dtype=dt)
        self._W = np.empty((9, 9), dtype=dt)
        self._T = None

    @property
    def state(self) -> list[float]:
        return self.x

    def _set_T(self, T: float) -> None:
        qa, qb, qp = self.q
        T2 = T * T
        self._Q0 = np.diag(np.array([T2 * qa] * 3 + [T2 * qb] * 3 + [T2 * qp] * 3, dtype=self._dt))
        self._Q = self._Q0.copy()
        self._qv = T2 * qa
        self._F[0:3, 3:6] = -T * self._As
        self._T = T

    def predict(self, a_t, w, Rt, T: float, Q_extra: np.ndarray | None = None) -> None:
        """x_k+1|k with the inputs of sample k: a_t (3, K_H), ω̂ (3, K_H), R_t(η̂) as 9 floats (row-major)."""
        if self._f32:
            T = self._dt.type(T)
        if T != self._T:
            self._set_T(T)
        v0, v1, v2, b0, b1, b2, z0, z1, z2 = self.x
        f = self._dt.type if self._f32 else float
        # the equations are the compiled _kernels.ekf2_model of the fast path (one source)
        vn, dz, Fv = _kernels.ekf2_model(self._As, v0, v1, v2, b0, b1, b2, *(f(v) for v in w), *(f(v) for v in a_t),
                                         *(f(v) for v in Rt), T)
        self.x = [f(vn[0]), f(vn[1]), f(vn[2]), b0, b1, b2, f(z0 + f(dz[0])), f(z1 + f(dz[1])), f(z2 + f(dz[2]))]
        F, P, W = self._F, self.P, self._W
        F.reshape(-1).put(_F2_IDX, Fv)
        np.matmul(F, P, out=W)
        np.matmul(W, F.T, out=P)
        if Q_extra is None:
            P += self._Q0
        else:
            q = self._qv
            (e00, e01, e02), (_, e11, e12), (_, _, e22) = Q_extra
            Q = self._Q
            Q.reshape(-1).put(_Q2_IDX, (q + e00, e01, e02, e01, q + e11, e12, e02, e12, q + e22))
            P += Q

    def update(self, y, r: float):
        """Fuse a vision position y (3, K_E) [m] with R_z = r I₃ [m²]. Returns (ν, S, NIS)."""
        x = self.x
        if self._f32:
            y, r = tuple(self._dt.type(v) for v in y), self._dt.type(r)
        nu = (y[0] - x[6], y[1] - x[7], y[2] - x[8])
        self.x, self.P, S, nis = block_update(self.P, x, 6, nu, r)
        return np.array(nu), S, nis

    def snapshot(self):
        return (list(self.x), self.P.copy())

    def restore(self, snap) -> None:
        self.x, self.P = list(snap[0]), snap[1].copy()


def __getattr__(name: str):  # the filterpy reference moved to qsim.estimation.reference (imports filterpy)
    if name == "FilterpyPositionEKF":
        from qsim.estimation.reference import FilterpyPositionEKF

        return FilterpyPositionEKF
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
