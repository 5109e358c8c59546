"""Per-filter harnesses: EKF1 and EKF2 of qsim's compiled functions, each on its own arrays (float64), for tests
of one filter in isolation. Every equation is a function of ``qsim.estimation._kernels`` (the ones the cascade
runs); these classes only hold a filter's state and covariance and call them in the order of one step:

* EKF1 (eq. (44)-(53), docs/equations.md §2.6 with E18): ``omega_hat``, ``ekf1_model``, ``ekf1_covariance``; update
  ``update`` (Joseph form, eq. (53)) with the yaw innovation wrapped;
* EKF2 (eq. (54)-(61), E20-E24): ``ekf2_model``, ``accumulate`` (ζ += T R_t v̂), ``ekf2_covariance``; ``update``.

Interface: ``x`` / ``state`` (a list), ``P``, ``predict(...)``, ``update(y, r) -> (ν, S, NIS)``, as the filterpy
references of ``oracles.filterpy_ekf``.
"""

from __future__ import annotations

import math

import numpy as np

from qsim.estimation import _kernels
from qsim.kinematics import rt_entries
from qsim.kinematics import wrap_angle

__all__ = ["AttitudeEKF", "PositionEKF", "accel_transform"]


def _update(P: np.ndarray, x: list, i0: int, nu: tuple, r: float, xe: np.ndarray):
    """The compiled Joseph-form update for a measurement of x[i0:i0+3] with R_z = r I₃ on a copy of ``P``:
    (x⁺ list, P⁺, S (3, 3), NIS)."""
    n = P.shape[0]
    P_new, xa = P.copy(), np.array(x, dtype=float)
    S, K, A = np.empty((3, 3)), np.empty((n, 3)), np.empty((n, n))
    nis = _kernels.update(P_new, xa, xe, i0, np.array(nu, dtype=float), float(r), S, K, A)
    return xa.tolist(), P_new, S, float(nis)


class AttitudeEKF:
    """EKF1: x = (Φ, Θ, Ψ, b_x, b_y, b_z). ``As``: A_s (3, 3); ``q_gyro``, ``q_bias``: σ_ω [rad²/s²], σ_ω,b
    [rad²/s⁴] (Table 4 variances); ``x0``, ``P0`` (6, 6)."""

    dim = 6

    def __init__(self, As, q_gyro: float, q_bias: float, x0, P0) -> None:
        self._As = np.ascontiguousarray(As, dtype=float)
        self.q_gyro, self.q_bias = float(q_gyro), float(q_bias)
        self.x = [float(v) for v in x0]
        self.P = np.array(P0, dtype=float)
        self._e = np.zeros(6)
        self._F, self._W = np.empty((6, 6)), np.empty((6, 6))

    @property
    def state(self) -> list[float]:
        return self.x

    def predict(self, u, T: float) -> None:
        """x_k|k−1 with the gyro sample u = ω_m,k−1 (K_S) held over T [s]."""
        phi, th, psi, b0, b1, b2 = self.x
        w = _kernels.omega_hat(self._As, float(u[0]), float(u[1]), float(u[2]), b0, b1, b2)
        eta, Frows, Qa = _kernels.ekf1_model(self._As, phi, th, psi, math.sin(phi), math.cos(phi), math.sin(th),
                                             math.cos(th), *w, float(T), self.q_gyro)
        _kernels.ekf1_covariance(self.P, Frows, Qa, T * T * self.q_bias, self._F, self._W)
        self.x = [eta[0], eta[1], eta[2], b0, b1, b2]

    def update(self, y, r: float):
        """Fuse a vision attitude y (rad) with R_z = r I₃. Returns (ν, S, NIS)."""
        x = self.x
        nu = (y[0] - x[0], y[1] - x[1], wrap_angle(y[2] - x[2]))
        self.x, self.P, S, nis = _update(self.P, x, 0, nu, r, self._e)
        return np.array(nu), S, nis


class PositionEKF:
    """EKF2: x = (v (K_H), a_b (K_S), ζ (K_E)). ``q_acc``, ``q_bias``, ``q_pos``: σ_a, σ_a,b, σ_v (Table 4
    variances); ``x0``, ``P0`` (9, 9)."""

    dim = 9

    def __init__(self, As, q_acc: float, q_bias: float, q_pos: float, x0, P0) -> None:
        self._As = np.ascontiguousarray(As, dtype=float)
        self.q = (float(q_acc), float(q_bias), float(q_pos))
        self.x = [float(v) for v in x0]
        self.P = np.array(P0, dtype=float)
        self._e = np.zeros(9)
        self._F, self._W = np.empty((9, 9)), np.empty((9, 9))

    @property
    def state(self) -> list[float]:
        return self.x

    def predict(self, a_t, w, Rt, T: float) -> None:
        """x_k+1|k with a_t (K_H), ω̂ (K_H) and R_t(η̂) (9 floats, row-major) of sample k."""
        v0, v1, v2, b0, b1, b2, z0, z1, z2 = self.x
        vn, dz, Fv = _kernels.ekf2_model(self._As, v0, v1, v2, b0, b1, b2, *map(float, w), *map(float, a_t),
                                         *map(float, Rt), float(T))
        xa = np.array((vn[0], vn[1], vn[2], b0, b1, b2, z0, z1, z2))
        for i in range(3):
            _kernels.accumulate(xa, self._e, 6 + i, float(dz[i]))
        self.x = xa.tolist()
        qa, qb, qp = self.q
        T2 = T * T
        _kernels.ekf2_covariance(self.P, Fv, self._As, float(T), T2 * qa, T2 * qb, T2 * qp, 0.0, 0.0, 0.0, 0.0, 0.0,
                                 0.0, self._F, self._W)

    def update(self, y, r: float):
        """Fuse a vision position y (K_E, m) with R_z = r I₃. Returns (ν, S, NIS)."""
        x = self.x
        nu = (y[0] - x[6], y[1] - x[7], y[2] - x[8])
        self.x, self.P, S, nis = _update(self.P, x, 6, nu, r, self._e)
        return np.array(nu), S, nis


def accel_transform(a_s, w, beta, eta, As, p_s, g: float):
    """The compiled transform (57) (``_kernels.accel_transform``) with R_t(η̂) from ``qsim.kinematics``:
    (a_t (3, K_H), R_t (9, row-major)) from a_s (K_S), ω̂, β̂ (K_H), η̂, A_s (9, row-major), p_s (K_H), g."""
    phi, th, psi = map(float, eta)
    Rt = rt_entries(math.cos(phi), math.sin(phi), math.cos(th), math.sin(th), math.cos(psi), math.sin(psi))
    a_t = _kernels.accel_transform(np.asarray(As, dtype=float).reshape(3, 3), np.asarray(p_s, dtype=float), float(g),
                                   *map(float, a_s), *map(float, w), *map(float, beta), Rt[6], Rt[7], Rt[8])
    return tuple(a_t), tuple(Rt)
