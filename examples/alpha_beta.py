"""An α-β estimator for qsim, in its own module: ``qsim run path --estimator examples.alpha_beta:AlphaBeta``.

A user plugin of the estimator seam (docs/plugins.md), written with the named records the loop hands over
(``sample.gyro``, ``sample.accel``, ``sample.position``, ``sample.rpy``; qsim.estimation.records):

* between vision samples, the IMU drives a strapdown prediction: η̇ = R_r⁻¹(η) A_s ω_s (eq. (4)),
  ζ̈ = R_t(η) A_s a_s − g e₃ (eq. (1)), integrated at the IMU's rate;
* at each vision sample (ζ_m, η_m) the α-β correction pulls the state towards it:
  ζ ← ζ + α e, ζ̇ ← ζ̇ + (β / T_v) e with e = ζ_m − ζ, and, with d = wrap(η_m − η), η ← η + α_η d and the
  Euler-rate bias b ← b − (k_b / T_v) d (η̇ = R_r⁻¹ A_s ω_s − b between samples).

It ignores the accelerometer bias, the IMU's lever arm and the vision latency, which the paper's cascade
estimates or models: ``python examples/alpha_beta.py`` flies `path` (20 s, MuJoCo, seed 0) on both and prints
what they are worth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qsim import Estimate
from qsim.kinematics import R_r_inv, R_t, wrap_angle


@dataclass(frozen=True)
class AlphaBetaSettings:
    alpha: float = 0.2  # position gain per vision sample [-], in (0, 1]
    beta: float = 0.02  # velocity gain per vision sample [-], in (0, 2)
    attitude_gain: float = 0.1  # attitude gain per vision sample [-], in (0, 1]
    bias_gain: float = 0.01  # Euler-rate bias gain per vision sample [-], in (0, 1]

    def __post_init__(self):
        for name, hi in (("alpha", 1.0), ("beta", 2.0), ("attitude_gain", 1.0), ("bias_gain", 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= hi:
                raise ValueError(f"estimator.{name}: expected a number in (0, {hi:g}], got {v!r}")


class AlphaBeta:
    kinds = ("imu", "pose")  # IMU samples first at a control instant, then vision: predict, then correct
    Settings = AlphaBetaSettings

    def __init__(self, params, settings, initial, rng):
        self.s = settings or AlphaBetaSettings()
        self.g = np.array([0.0, 0.0, params.vehicle.g])
        self.A_s = R_t(params.imu.rpy)  # sensor frame K_S → body K_H
        self.p = np.array(initial.position_W, float)
        self.v = np.array(initial.velocity_W, float)
        self.eta = np.array(initial.rpy, float)
        self.rate = np.zeros(3)
        self.b = np.zeros(3)  # the gyro's bias in Euler-rate coordinates [rad/s]
        self.t_imu = self.t_pose = None

    def update(self, kind, t_measured, sample):
        if kind == "imu":
            w_B, f_B = self.A_s @ sample.gyro, self.A_s @ sample.accel
            self.rate = R_r_inv(self.eta) @ w_B - self.b
            if self.t_imu is not None and t_measured > self.t_imu:
                dt = t_measured - self.t_imu
                acc = R_t(self.eta) @ f_B - self.g
                self.p += dt * self.v + 0.5 * dt * dt * acc
                self.v += dt * acc
                self.eta += dt * self.rate
            self.t_imu = t_measured
        elif kind == "pose":
            T = 1.0 / 25.0 if self.t_pose is None else max(1e-3, t_measured - self.t_pose)
            self.t_pose = t_measured
            s = self.s
            e = np.asarray(sample.position) - self.p
            self.p += s.alpha * e
            self.v += (s.beta / T) * e
            d = np.asarray(sample.rpy) - self.eta
            d[2] = wrap_angle(d[2])
            self.eta += s.attitude_gain * d
            self.b -= (s.bias_gain / T) * d

    def estimate(self, t):
        return Estimate(tuple(self.p), tuple(self.v), tuple(self.eta), tuple(self.rate))

    # the state it keeps between samples, declared so that `qsim analyze` can linearise a loop flying it
    state_names = tuple(f"ab_{n}_{a}" for n in ("p", "v", "eta", "rate", "b") for a in "xyz")

    def get_state(self):
        return np.concatenate([self.p, self.v, self.eta, self.rate, self.b])

    def set_state(self, x):
        x = np.asarray(x, dtype=float)
        self.p, self.v, self.eta, self.rate, self.b = (x[i:i + 3].copy() for i in range(0, 15, 3))


if __name__ == "__main__":  # fly it on path against the cascade
    import qsim

    sc = qsim.load_scenario("path").with_overrides({"duration": 20.0}, variants=())
    for name in ("examples.alpha_beta:AlphaBeta", "cascade"):
        m = qsim.simulate(sc.with_overrides({"estimator": name}), seed=0).metrics
        print(f"{name:32s} estimate RMS {m['est_position_rms_m'] * 1e3:5.1f} mm, max tracking error "
              f"{m['position_max_m'] * 1e3:5.1f} mm, crashed: {m['crashed']}")
