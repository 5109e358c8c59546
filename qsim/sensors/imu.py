"""IMU: three-axis gyro and accelerometer in the sensor frame K_S (docs/equations.md §2.6, eq. (44)-(47), (54)-(55)).

    ω_m = A_sᵀ ω + b_ω + n_ω                  gyro [rad/s], eq. (44)-(45)
    a_m = a_s + b_a + n_a                      accelerometer [m/s²], a_s = PlantState.specific_force_S (eq. (55))
    b_{k+1} = b_k + T w,  w ~ N(0, σ_b² I₃)   bias random walks, discrete form of (47) as in EKF1/EKF2 (§2.6)

with T = 1/rate_hz. σ_b is the std of the bias-drift *rate* (Table 4 read as variances, §3.3), so the bias
moves by T σ_b per sample: 5e-6 rad/s and 2e-5 m/s² per 10 ms step, the figures §3.3 quotes. (This is the
filters' own discretisation, not the exact integral of continuous white noise, whose per-step std would be
σ_b √T; the difference only rescales σ_b.) The reading at sample k uses b_k; the biases then step once per
scheduled sample, whether or not the sample is dropped.

Where the noise-free values come from:

* accelerometer: ``state.specific_force_S`` on every plant (MuJoCo's own accelerometer at site "imu" on
  :class:`~qsim.plant.mujoco_plant.MujocoPlant`, eq. (55) on :class:`~qsim.plant.analytic.AnalyticPlant`).
* gyro: after :meth:`Imu.bind` to a MujocoPlant, MuJoCo's own gyro sensor at site "imu"
  (``data.sensordata``); otherwise A_sᵀ ω_B from the state, with A_s = R_t(mount.rpy).

``values`` order: (ω_x, ω_y, ω_z) [rad/s] then (a_x, a_y, a_z) [m/s²], all in K_S.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from qsim.params import ImuMount
from qsim.plant.base import PlantState
from qsim.sensors.base import (
    Measurement, NormalBlock, SensorConfig, cfg, dropout_threshold, in_outage, register,
)

_new = tuple.__new__  # Measurement(...) without the namedtuple's Python-level constructor

__all__ = ["ImuConfig", "Imu"]

# Initial biases: not in the paper. Chosen as typical MEMS turn-on biases (~0.5°/s, ~5 mg) and
# non-zero on every axis so a test or an estimator sees each axis; EKF1's Σ₀ (0.01 rad/s)² covers them.
DEFAULT_GYRO_BIAS0 = (0.01, -0.005, 0.008)  # rad/s
DEFAULT_ACCEL_BIAS0 = (0.05, -0.03, 0.04)  # m/s²


@dataclass(frozen=True)
class ImuConfig(SensorConfig):
    """IMU noise and bias (Table 4 read as variances, docs/equations.md §3.3). The mount A_s, p_s is a plant
    property (``QuadParams.imu``), not part of this config."""

    sensor = "imu"
    noise_fields: ClassVar[tuple[str, ...]] = ("gyro_noise_std", "gyro_bias_walk_std", "accel_noise_std", "accel_bias_walk_std")  # scaled by Scenario.noise_scale

    rate_hz: float = cfg(100.0, "Hz", "positive", "IMU sample rate (docs/equations.md §0.7)")
    gyro_noise_std: float = cfg(0.02, "rad/s", "nonneg", "white noise n_ω std, √σ_ω (Table 4)")
    gyro_bias_walk_std: float = cfg(5e-4, "rad/s^2", "nonneg", "bias-drift rate std √σ_ω,b (Table 4, E32)")
    gyro_bias0: tuple[float, float, float] = cfg(DEFAULT_GYRO_BIAS0, "rad/s", "finite", "initial gyro bias b_ω,0", n=3)
    accel_noise_std: float = cfg(0.01, "m/s^2", "nonneg", "white noise n_a std, √σ_a (Table 4)")
    accel_bias_walk_std: float = cfg(2e-3, "m/s^3", "nonneg", "bias-drift rate std √σ_a,b (Table 4, E32)")
    accel_bias0: tuple[float, float, float] = cfg(DEFAULT_ACCEL_BIAS0, "m/s^2", "finite", "initial accelerometer bias b_a,0", n=3)


@register("imu")
class Imu:
    """Gyro + accelerometer. ``mount`` gives A_s for the state-based gyro (default ``QuadParams().imu``);
    :meth:`bind` replaces it with the plant's own mount."""

    kind = "imu"  # the measurement kind estimators ask for (qsim.estimation.api): gyro ω_s (K_S) [rad/s] and specific force a_s (K_S) [m/s²]
    trusted = True  # measure() sets Measurement.valid (all values finite), with fields' length
    config_cls = ImuConfig
    fields = ("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s", "acc_x_m_s2", "acc_y_m_s2", "acc_z_m_s2")

    def __init__(self, config: ImuConfig | None = None, mount: ImuMount | None = None) -> None:
        self.config = config if config is not None else ImuConfig()
        c = self.config
        self.rate_hz = c.rate_hz
        self.latency_s = c.latency_s
        self._T = 1.0 / c.rate_hz
        self._sg, self._sa = c.gyro_noise_std, c.accel_noise_std
        self._wg, self._wa = self._T * c.gyro_bias_walk_std, self._T * c.accel_bias_walk_std
        self._drop_z = dropout_threshold(c.dropout_prob)
        self._noise = NormalBlock(13)  # 3 gyro, 3 accel, 3 + 3 bias steps, 1 dropout draw
        # biases, noise scales and the last readings in one array (see qsim/sensors/_kernels.py); the kernels
        # module (numba) is imported here, not with the config, so scenario validation stays light
        from qsim.sensors import _kernels as _k

        self._b = np.zeros(_k.NB)
        self._b[_k.B_SG:_k.B_WA + 1] = (self._sg, self._sa, self._wg, self._wa)
        self._out = slice(_k.B_OUT, _k.B_OUT + 6)
        self._sample = _k.imu_sample
        _k.warm()
        self._plant_data = None
        self._no_gyro = np.zeros(3)
        self.set_mount(mount if mount is not None else ImuMount())
        self.reset()

    # ----------------------------------------------------------------------------------------------
    def set_mount(self, mount: ImuMount) -> None:
        """Use A_s = R_t(mount.rpy) for the gyro computed from the state."""
        self.mount = mount
        from qsim.kinematics import R_t  # compiled kinematics: loaded with the first IMU, not with its config

        self._AsT = tuple(R_t(mount.rpy).T.ravel().tolist())

    def bind(self, plant) -> None:
        """Take the mount from ``plant.params.imu``; on a MujocoPlant, read the gyro from MuJoCo's sensor."""
        self.set_mount(plant.params.imu)
        model = getattr(plant, "model", None)
        if model is not None and hasattr(plant, "data"):
            self._plant_data = plant.data
            self._sensordata = plant.data.sensordata  # a view: MjData's arrays keep their memory
            self._gyro_adr = int(model.sensor_adr[model.sensor("gyro").id])
        else:
            self._plant_data = None

    def reset(self) -> None:
        c = self.config
        self._b[0:6] = (*c.gyro_bias0, *c.accel_bias0)
        self._noise.clear()

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        """True gyro bias b_ω [rad/s] that the next sample will carry (ground truth for estimators)."""
        return tuple(self._b[0:3].tolist())

    @property
    def accel_bias(self) -> tuple[float, float, float]:
        """True accelerometer bias b_a [m/s²] that the next sample will carry."""
        return tuple(self._b[3:6].tolist())

    @property
    def biases(self) -> tuple[float, ...]:
        """``gyro_bias`` and ``accel_bias`` as one 6-tuple."""
        return tuple(self._b[0:6].tolist())

    def ideal(self, state: PlantState) -> tuple[float, ...]:
        """Noise- and bias-free (ω_S, a_S) in K_S from the plant (see module docstring)."""
        d = self._plant_data
        if d is not None and d.time == state.t:
            a = self._gyro_adr
            gx, gy, gz = self._sensordata[a:a + 3].tolist()
        else:  # analytic plant, or a state that is not the MuJoCo plant's current one
            m0, m1, m2, m3, m4, m5, m6, m7, m8 = self._AsT
            wx, wy, wz = state.omega_B.tolist()
            gx = m0 * wx + m1 * wy + m2 * wz
            gy = m3 * wx + m4 * wy + m5 * wz
            gz = m6 * wx + m7 * wy + m8 * wz
        ax, ay, az = state.specific_force_S.tolist()
        return (gx, gy, gz, ax, ay, az)

    def sample_inputs(self, state: PlantState, t: float, rng: np.random.Generator) -> tuple:
        """The arguments of the compiled sample (``qsim.sensors._kernels.imu_sample``) for the sample at t: (gyro
        source, its offset, accelerometer, noise block, its row, the sensor's array, the dropout threshold, in an
        outage). Draws the sample's noise row."""
        nz, i = self._noise.block(rng)
        outages = self.config.outages
        blocked = bool(outages) and in_outage(outages, t)
        d = self._plant_data
        if d is not None and d.time == state.t:  # MuJoCo's gyro, read by the kernel (ideal())
            gyro, adr = self._sensordata, self._gyro_adr
        elif nz[i, 12] < self._drop_z or blocked:
            gyro, adr = self._no_gyro, 0  # no sample: the biases still step
        else:
            gyro, adr = np.array(self.ideal(state)[0:3]), 0
        return gyro, adr, state.specific_force_S, nz, i, self._b, self._drop_z, blocked

    def measurement(self, code: int, t: float) -> Measurement | None:
        """The Measurement of a sample whose compiled step returned ``code`` (0: none)."""
        if not code:
            return None
        vals = tuple(self._b[self._out].tolist())
        return _new(Measurement, (t, t + self.latency_s, "imu", vals, code == 1))

    def measure(self, state: PlantState, t: float, rng: np.random.Generator) -> Measurement | None:
        return self.measurement(self._sample(*self.sample_inputs(state, t, rng)), t)
