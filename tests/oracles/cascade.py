"""The cascade of Fig. 2 once more, in plain Python and numpy around the filterpy filters: the oracle of
``qsim.estimation.cascade.CascadeEstimator`` (whose one implementation is the compiled ``_kernels``).

Written from the equations, not from the kernels: the transform (57) with E20, the coupling noise κ T² J_g Σ_η
J_gᵀ, the outputs η̇ = R_r⁻¹(η̂) ω̂ (E1, E27) and ζ̇ = R_t(η̂) v̂, and R_t from scipy's rotations. The order
inside one IMU time t_k (docs/equations.md §2.6): predict k−1 → k with the inputs of sample k−1 (ω_m,k−1 for EKF1;
a_t,k−1, ω̂_k−1, R_t(η̂_k−1) for EKF2, formed with EKF1's posterior at k−1; β̂ = (ω̂_k−1 − ω̂_k−2) / T_k−1), then
fuse the vision samples measured at t_k; a late vision sample goes back to the state at its measurement time,
is fused there and the stored IMU samples are replayed. float64, the "white" coupling model (the "state" model
has its own closed-form tests in ``tests/unit/test_estimation.py``).

:class:`OracleEstimator` puts it behind the estimator seam (``qsim.estimation.api``), so a whole closed-loop
flight can be flown on it and compared with the built-in cascade.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation

from oracles.filterpy_ekf import FilterpyAttitudeEKF, FilterpyPositionEKF
from qsim.estimation.api import Estimate
from qsim.estimation.cascade import EstimateOutputs, VisionUpdate  # the record types only
from qsim.estimation.config import EstimatorConfig

__all__ = ["OracleCascade", "OracleEstimator", "accel_transform", "coupling_block", "R_t"]


def R_t(eta) -> np.ndarray:
    """R_t(η) = R_z(Ψ) R_y(Θ) R_x(Φ), K_H → K_E (eq. (1)), from scipy's intrinsic Z-Y-X rotation."""
    phi, th, psi = eta
    return Rotation.from_euler("ZYX", [psi, th, phi]).as_matrix()


def R_r_inv(eta) -> np.ndarray:
    """η̇ = R_r⁻¹(η) ω (eq. (4) inverted, E1)."""
    phi, th = eta[0], eta[1]
    return np.array([[1.0, math.sin(phi) * math.tan(th), math.cos(phi) * math.tan(th)],
                     [0.0, math.cos(phi), -math.sin(phi)],
                     [0.0, math.sin(phi) / math.cos(th), math.cos(phi) / math.cos(th)]])


def accel_transform(a_s, w, beta, eta, As, p_s, g: float) -> np.ndarray:
    """Eq. (57) with E20 (z up, G = (0, 0, +g)): a_t = A_s a_s − β̂ × p_s − ω̂ × (ω̂ × p_s) − R_t(η̂)ᵀ G."""
    w, beta, p_s = np.asarray(w, float), np.asarray(beta, float), np.asarray(p_s, float)
    return (As @ np.asarray(a_s, float) - np.cross(beta, p_s) - np.cross(w, np.cross(w, p_s))
            - R_t(eta).T @ np.array([0.0, 0.0, g]))


def coupling_block(eta, P1: np.ndarray, g: float, T: float, tau: float) -> np.ndarray:
    """κ T² J_g Σ_η J_gᵀ, κ = (1+ρ)/(1−ρ), ρ = e^(−T/τ): EKF1's attitude covariance as EKF2 velocity input
    noise (``EstimatorConfig.attitude_coupling``), J_g = ∂(R_t(η)ᵀ G)/∂(Φ, Θ) with R_tᵀG = g (−S_Θ, S_Φ C_Θ, C_Φ C_Θ)."""
    phi, th = eta[0], eta[1]
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
    J = g * np.array([[0.0, -ct], [cf * ct, -sf * st], [-sf * ct, -cf * st]])
    rho = math.exp(-T / tau)
    return (1.0 + rho) / (1.0 - rho) * T * T * (J @ P1[0:2, 0:2] @ J.T)


class OracleCascade:
    """EKF1 → transform (57) → EKF2 with vision, on filterpy's filters. The interface of the tests'
    ``CascadeEstimator`` use: ``imu(t, gyro, accel)``, ``vision(t_measured, position, rpy) -> bool``,
    ``outputs()`` (ζ̂, R_t v̂, η̂, R_r⁻¹ ω̂, ω̂), ``ekf1`` / ``ekf2`` (``state``, ``P``), ``last_update``,
    ``replayed_steps``, ``vision_updates``."""

    def __init__(self, params, config: EstimatorConfig | None = None, *, rpy0=(0.0, 0.0, 0.0),
                 position0=(0.0, 0.0, 0.0), velocity0_W=(0.0, 0.0, 0.0), max_latency_s: float = 0.0) -> None:
        c = config if config is not None else EstimatorConfig()
        if c.attitude_coupling and c.attitude_coupling_model != "white":
            raise NotImplementedError("the oracle covers attitude_coupling_model 'white'")
        if c.initial_error != "none" or c.vision_gate_prob > 0.0:
            raise NotImplementedError("the oracle covers initial_error 'none' without a vision gate")
        self._As = R_t(params.imu.rpy)
        self._ps = np.asarray(params.imu.position_B, float)
        self._g = float(params.vehicle.g)
        self._r1, self._r2 = c.R_attitude, c.R_position
        self._tau = c.attitude_error_tau_s if c.attitude_coupling else None
        P1 = np.diag([c.attitude_std0**2] * 3 + [c.gyro_bias_std0**2] * 3)
        P2 = np.diag([c.velocity_std0**2] * 3 + [c.accel_bias_std0**2] * 3 + [c.position_std0**2] * 3)
        v0_H = R_t(rpy0).T @ np.asarray(velocity0_W, float)
        self.ekf1 = FilterpyAttitudeEKF(self._As, c.gyro_noise_std**2, c.gyro_bias_walk_std**2,
                                        [*map(float, rpy0), 0.0, 0.0, 0.0], P1)
        self.ekf2 = FilterpyPositionEKF(self._As, c.accel_noise_std**2, c.accel_bias_walk_std**2,
                                        c.position_walk_std**2, [*v0_H, 0.0, 0.0, 0.0, *map(float, position0)], P2)
        self._replay = max_latency_s > 0.0
        self._window = max(c.replay_window_s, max_latency_s) + 1e-9
        self._hist: deque = deque()  # [t, sample, snapshot after it, vision samples fused at t]
        self._last = None  # (t, gyro, accel) of the newest IMU sample
        self._w_prev = None  # ω̂ of the sample before it
        self._T_prev = None
        self.last_update = None
        self.replayed_steps = self.vision_updates = self.stale = 0

    def imu(self, t: float, gyro, accel) -> None:
        sample = (float(t), tuple(map(float, gyro)), tuple(map(float, accel)))
        if self._last is not None:
            if not sample[0] > self._last[0]:
                return
            self._propagate(sample)
        self._last = sample
        if self._replay:
            self._hist.append([sample[0], sample, self._snapshot(), None])
            while self._hist[-1][0] - self._hist[0][0] > self._window:
                self._hist.popleft()

    def _propagate(self, sample) -> None:
        """Both predictions from the newest sample's time to ``sample``'s, with the newest sample's inputs."""
        t0, g, a = self._last
        T = sample[0] - t0
        if self._T_prev is not None and abs(T - self._T_prev) < 1e-9:
            T = self._T_prev  # the same period up to the round-off of k·T_s
        x1 = self.ekf1.state
        eta = x1[0:3]
        w = self._As @ (np.asarray(g) - np.asarray(x1[3:6]))
        beta = np.zeros(3) if self._w_prev is None else (w - self._w_prev) / self._T_prev
        a_t = accel_transform(a, w, beta, eta, self._As, self._ps, self._g)
        Q_extra = None if self._tau is None else coupling_block(eta, self.ekf1.P, self._g, T, self._tau)
        Rt = R_t(eta).ravel()
        self.ekf1.predict(g, T)
        self.ekf2.predict(a_t, w, Rt, T, Q_extra)
        self._w_prev, self._T_prev, self._last = w, T, sample

    def _fuse(self, t_measured, position, rpy) -> None:
        nu1, S1, nis1 = self.ekf1.update(rpy, self._r1)
        nu2, S2, nis2 = self.ekf2.update(position, self._r2)
        self.vision_updates += 1
        self.last_update = VisionUpdate(float(t_measured), nu1, S1, nis1, nu2, S2, nis2)

    def vision(self, t_measured: float, position, rpy) -> bool:
        last, h = self._last, self._hist
        if last is None or t_measured >= last[0] - 1e-9 or not self._replay:
            self._fuse(t_measured, position, rpy)
            if self._replay and h:
                h[-1][3] = (h[-1][3] or []) + [(t_measured, tuple(position), tuple(rpy))]
                h[-1][2] = self._snapshot()
            return True
        j = next((i for i in range(len(h) - 1, -1, -1) if h[i][0] <= t_measured + 1e-9), None)
        if j is None:
            self.stale += 1
            return False
        self._restore(h[j][2])
        self._fuse(t_measured, position, rpy)
        h[j][3] = (h[j][3] or []) + [(t_measured, tuple(position), tuple(rpy))]
        h[j][2] = self._snapshot()
        for i in range(j + 1, len(h)):
            self._propagate(h[i][1])
            for tm, pos, att in h[i][3] or ():
                self._fuse(tm, pos, att)
            h[i][2] = self._snapshot()
            self.replayed_steps += 1
        return True

    def outputs(self):
        """(ζ̂, R_t(η̂) v̂, η̂, R_r⁻¹(η̂) ω̂, ω̂) at the newest IMU time, ω̂ = A_s (ω_m,k − b̂_k)."""
        x1, x2 = np.array(self.ekf1.state), np.array(self.ekf2.state)
        eta = x1[0:3]
        w = self._As @ (np.asarray(self._last[1]) - x1[3:6]) if self._last is not None else np.zeros(3)
        return EstimateOutputs(x2[6:9], R_t(eta) @ x2[0:3], eta, R_r_inv(eta) @ w, w)

    def _snapshot(self):
        return (self.ekf1.snapshot(), self.ekf2.snapshot(), self._last, self._w_prev, self._T_prev)

    def _restore(self, snap) -> None:
        s1, s2, self._last, self._w_prev, self._T_prev = snap
        self.ekf1.restore(s1)
        self.ekf2.restore(s2)


class OracleEstimator:
    """:class:`OracleCascade` behind the estimator seam (``kinds``, ``update``, ``estimate``), built from the
    scenario's estimator settings (``config``, class attribute set by the test) and its start state."""

    kinds = ("imu", "pose")
    config: EstimatorConfig | None = None
    max_latency_s = 0.0

    def __init__(self, params, settings=None, initial=None, rng=None) -> None:
        self.c = OracleCascade(params, self.config, rpy0=initial.rpy, position0=initial.position_W,
                               velocity0_W=initial.velocity_W, max_latency_s=self.max_latency_s)

    def update(self, kind: str, t_measured: float, values: tuple) -> None:
        if kind == "imu":
            self.c.imu(t_measured, values[0:3], values[3:6])
        else:  # pose: ζ, η
            self.c.vision(t_measured, values[0:3], values[3:6])

    def estimate(self, t: float) -> Estimate:
        pos, vel, rpy, rate, _ = self.c.outputs()
        return Estimate(tuple(pos), tuple(vel), tuple(rpy), tuple(rate))
