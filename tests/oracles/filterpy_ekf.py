"""The filterpy references of EKF1 and EKF2: ``filterpy.kalman.ExtendedKalmanFilter`` subclasses (``x`` a
column, ``state`` a list, ``P``, ``predict``, ``update(y, r) -> (ν, S, NIS)``, ``snapshot()``/``restore()``).

Their f, F and Q are written here in numpy from eq. (49)-(50) (with E18) and (54)-(61) (with E20-E24), and
their covariance algebra is filterpy's: an oracle independent of ``qsim.estimation._kernels``, which the
compiled filters are tested against (``oracles.cascade`` runs them in the cascade's step order). Only tests
import this module (filterpy imports ``scipy.stats``, about 2 s).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from qsim.kinematics import wrap_angle

__all__ = ["FilterpyAttitudeEKF", "FilterpyPositionEKF"]


class FilterpyAttitudeEKF(ExtendedKalmanFilter):
    """EKF1 as a ``filterpy`` ExtendedKalmanFilter: :meth:`predict_x` is the nonlinear f of eq. (49) and
    sets the analytic Jacobian F and Q before filterpy propagates P; :meth:`update` goes through filterpy's
    own Joseph-form update with C = [I 0] and a yaw-wrapping residual. Same interface as ``oracles.filters.AttitudeEKF``."""

    dim = 6

    def __init__(self, As, q_gyro: float, q_bias: float, x0, P0) -> None:
        super().__init__(dim_x=6, dim_z=3)
        self._As_m = np.asarray(As, dtype=float)
        self.q_gyro, self.q_bias = float(q_gyro), float(q_bias)
        self.x = np.array(x0, dtype=float).reshape(6, 1)
        self.P = np.array(P0, dtype=float)
        self._C = np.hstack([np.eye(3), np.zeros((3, 3))])

    # filterpy keeps x as a (6, 1) column; the cascade reads a flat list
    @property
    def state(self) -> list[float]:
        return self.x.ravel().tolist()

    def predict_x(self, u=0) -> None:
        gyro, T = u
        x = self.x.ravel()
        eta, b = x[:3], x[3:]
        phi, th = eta[0], eta[1]
        Rri = np.array([[1.0, math.sin(phi) * math.tan(th), math.cos(phi) * math.tan(th)],
                        [0.0, math.cos(phi), -math.sin(phi)],
                        [0.0, math.sin(phi) / math.cos(th), math.cos(phi) / math.cos(th)]])
        w = self._As_m @ (np.asarray(gyro, float) - b)
        p, q, r = w
        sf, cf, ct, st = math.sin(phi), math.cos(phi), math.cos(th), math.sin(th)
        J = np.array([[(cf * q - sf * r) * math.tan(th), (sf * q + cf * r) / ct**2, 0.0],
                      [-sf * q - cf * r, 0.0, 0.0],
                      [(cf * q - sf * r) / ct, (sf * q + cf * r) * st / ct**2, 0.0]])
        M = Rri @ self._As_m
        F = np.eye(6)
        F[:3, :3] += T * J
        F[:3, 3:] = -T * M
        Bw = np.zeros((6, 6))
        Bw[:3, :3] = T * M
        Bw[3:, 3:] = T * np.eye(3)
        Rw = np.diag([self.q_gyro] * 3 + [self.q_bias] * 3)
        self.F = F
        self.Q = Bw @ Rw @ Bw.T
        self.x = np.concatenate([eta + T * Rri @ w, b]).reshape(6, 1)

    @staticmethod
    def _residual(z, hx):
        d = z - hx
        d[2, 0] = wrap_angle(float(d[2, 0]))
        return d

    def update(self, y, r: float):  # type: ignore[override]
        z = np.asarray(y, dtype=float).reshape(3, 1)
        C = self._C
        super().update(z, lambda x: C, lambda x: C @ x, R=np.eye(3) * r, residual=self._residual)
        nu = self.y.ravel()
        return nu, self.S, float(nu @ self.SI @ nu)

    def predict(self, u, T: float) -> None:  # type: ignore[override]
        super().predict(u=(u, T))

    def snapshot(self):
        return (self.x.copy(), self.P.copy())

    def restore(self, snap) -> None:
        self.x, self.P = snap[0].copy(), snap[1].copy()


class FilterpyPositionEKF(ExtendedKalmanFilter):
    """EKF2 as a ``filterpy`` ExtendedKalmanFilter (linear time-varying: F and Q rebuilt each prediction,
    the measurement Jacobian is C = [0 0 I]). Same interface as ``oracles.filters.PositionEKF``."""

    dim = 9

    def __init__(self, As, q_acc: float, q_bias: float, q_pos: float, x0, P0) -> None:
        super().__init__(dim_x=9, dim_z=3)
        self._As_m = np.asarray(As, dtype=float)
        self.q = (float(q_acc), float(q_bias), float(q_pos))
        self.x = np.array(x0, dtype=float).reshape(9, 1)
        self.P = np.array(P0, dtype=float)
        self._C = np.hstack([np.zeros((3, 6)), np.eye(3)])

    @property
    def state(self) -> list[float]:
        return self.x.ravel().tolist()

    def predict_x(self, u=0) -> None:
        a_t, w, Rt, T, Q_extra = u
        wx, wy, wz = w
        W = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
        F = np.eye(9)
        F[:3, :3] -= T * W
        F[:3, 3:6] = -T * self._As_m
        F[6:, :3] = T * np.asarray(Rt, float).reshape(3, 3)
        Bw = np.zeros((9, 9))
        Bw[:3, :3] = T * self._As_m
        Bw[3:6, 3:6] = T * np.eye(3)
        Bw[6:, 6:] = T * np.eye(3)
        qa, qb, qp = self.q
        Q = Bw @ np.diag([qa] * 3 + [qb] * 3 + [qp] * 3) @ Bw.T
        if Q_extra is not None:
            Q[:3, :3] += np.asarray(Q_extra)
        self.F, self.Q = F, Q
        Bu = np.zeros((9, 1))
        Bu[:3, 0] = T * np.asarray(a_t, float)
        self.x = F @ self.x + Bu

    def predict(self, a_t, w, Rt, T: float, Q_extra: np.ndarray | None = None) -> None:  # type: ignore[override]
        super().predict(u=(a_t, w, Rt, T, Q_extra))

    def update(self, y, r: float):  # type: ignore[override]
        z = np.asarray(y, dtype=float).reshape(3, 1)
        C = self._C
        super().update(z, lambda x: C, lambda x: C @ x, R=np.eye(3) * r)
        nu = self.y.ravel()
        return nu, self.S, float(nu @ self.SI @ nu)

    def snapshot(self):
        return (self.x.copy(), self.P.copy())

    def restore(self, snap) -> None:
        self.x, self.P = snap[0].copy(), snap[1].copy()
