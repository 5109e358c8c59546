"""Estimator configuration: Table 4 noise (read as variances, docs/equations.md §3.3), Σ₀, and the choices
the paper leaves open. All values are standard deviations here (the square roots of Table 4's σ's), in
the same units as the sensor configs, so ``--set estimator.gyro_noise_std=0.04`` reads like the IMU's key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from qsim.sensors.base import ValidatedConfig, cfg

__all__ = ["EstimatorConfig", "EKF1_ATTITUDE_ERROR_TAU_S"]

# EKF1's steady-state attitude-error time constant at Table 4 noise with R_z = σ_η I (docs/equations.md §4,
# "EKF1 steady state": 0.873 s). Used to turn EKF1's attitude covariance into an equivalent white
# input noise of EKF2 (see EstimatorConfig.attitude_coupling).
EKF1_ATTITUDE_ERROR_TAU_S = 0.873


@dataclass(frozen=True)
class EstimatorConfig(ValidatedConfig):
    """Both EKFs of Section 5. ``--set estimator.FIELD=VALUE`` in a scenario."""

    sensor = "estimator"
    removed = {"impl": "the compiled kernels are the estimator's one implementation (interpreted with "
                       "NUMBA_DISABLE_JIT=1); the filterpy reference is a test oracle (tests/oracles), not a runtime path"}

    # EKF1 process noise R_w = diag(σ_ω I, σ_ω,b I) and measurement noise R_z (Table 4 / §3.3)
    gyro_noise_std: float = cfg(0.02, "rad/s", "nonneg", "√σ_ω: gyro white noise assumed by EKF1")
    gyro_bias_walk_std: float = cfg(5e-4, "rad/s^2", "nonneg", "√σ_ω,b: gyro bias drift rate assumed by EKF1")
    vision_attitude_std: float = cfg(math.radians(1.0), "rad", "positive", "√R_z of EKF1 (σ_η, §3.3 recommended reading)")
    # EKF2 process noise R_w = diag(σ_a I, σ_a,b I, σ_v I) and measurement noise R_z
    accel_noise_std: float = cfg(0.01, "m/s^2", "nonneg", "√σ_a: accelerometer white noise assumed by EKF2")
    accel_bias_walk_std: float = cfg(2e-3, "m/s^3", "nonneg", "√σ_a,b: accelerometer bias drift rate assumed by EKF2")
    position_walk_std: float = cfg(2.5e-3, "m/s", "nonneg", "√σ_v: position process noise v_ζ,n of EKF2")
    vision_position_std: float = cfg(0.02, "m", "positive", "√R_z of EKF2 (σ_ξ, §3.3 recommended reading)")
    vision_noise_scale: float = cfg(1.0, "", "positive",
                                    "multiplies both vision stds above (R_z of both EKFs × its square): the "
                                    "vision noise the filters assume, apart from the sensor's true noise "
                                    "(sensors.vision.*, noise_scale); 0.25 = over-confident, 4 = under-confident")
    literal_table4_R: bool = cfg(False, "", "bool",
                                 "read R_ω,0, R_a,0 literally as 9e-6·σ (docs/equations.md §3.3; the filter then "
                                 "passes vision through)")
    # initial covariance Σ₀ (§3.3) as standard deviations
    attitude_std0: float = cfg(math.radians(1.0), "rad", "positive", "Σ₀ of η")
    gyro_bias_std0: float = cfg(0.01, "rad/s", "positive", "Σ₀ of the gyro bias")
    velocity_std0: float = cfg(0.1, "m/s", "positive", "Σ₀ of v")
    accel_bias_std0: float = cfg(0.1, "m/s^2", "positive", "Σ₀ of the accelerometer bias")
    position_std0: float = cfg(0.02, "m", "positive", "Σ₀ of ζ")
    # cascade coupling (not in the paper; see README "Estimator")
    attitude_coupling: bool = cfg(True, "", "bool",
                                  "add EKF1's attitude uncertainty to EKF2's input noise: the gravity term "
                                  "R_t(η̂)ᵀG of (57) carries EKF1's error into a_t (False = the paper's EKF2)")
    attitude_coupling_model: str = cfg("white", "", "choice",
                                       "how EKF2 carries EKF1's error with attitude_coupling: 'white' (an equivalent "
                                       "white input noise, right variance but wrong spectrum: EKF2's horizontal "
                                       "innovations come out negatively correlated) or 'state' (EKF2 estimates EKF1's "
                                       "error e1 = (attitude, gyro bias) with EKF1's own error dynamics and gain, and "
                                       "carries it through the gravity term, ω̂ × v and R_t(η̂) v; compiled path only)",
                                       choices=("white", "state"))
    attitude_error_tau_s: float = cfg(EKF1_ATTITUDE_ERROR_TAU_S, "s", "positive",
                                      "correlation time of EKF1's attitude error used for that coupling")
    initial_error: str = cfg("none", "", "choice",
                             "'none': the initial estimate is the scenario's start state with zero biases; "
                             "'sample': add an error drawn from Σ₀ (the seed's 'estimator' stream), so the "
                             "initial error matches the prior, as a consistency test needs",
                             choices=("none", "sample"))
    replay_window_s: float = cfg(0.5, "s", "nonneg",
                                 "how far back a late vision sample is fused at its true time (IMU replay); "
                                 "older samples are rejected and counted")
    vision_gate_prob: float = cfg(0.0, "", "nonneg",
                                  "χ² innovation gate on the vision updates: a sample whose NIS (EKF1's or "
                                  "EKF2's, 3 dof) exceeds the χ²₃ quantile of this probability is rejected and "
                                  "counted (vision_gated); 0 = no gate (the paper's filters), e.g. 0.999")

    # -- derived variances ------------------------------------------------------------------------
    @property
    def R_attitude(self) -> float:
        """R_z of EKF1 per axis [rad²]."""
        v = (self.vision_attitude_std * self.vision_noise_scale)**2
        return 9e-6 * v if self.literal_table4_R else v

    @property
    def R_position(self) -> float:
        """R_z of EKF2 per axis [m²]."""
        v = (self.vision_position_std * self.vision_noise_scale)**2
        return 9e-6 * v if self.literal_table4_R else v
