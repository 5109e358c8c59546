"""Vision: external camera system measuring position ζ and attitude η (docs/equations.md §2.6, eq. (48), (58)).

    ζ_m = ζ + ζ_n,  ζ_n ~ N(0, σ_ξ² I₃)      position in K_E [m]
    η_m = η + η_n,  η_n ~ N(0, σ_η² I₃)      (Φ, Θ, Ψ) [rad]; Ψ is continuous (not wrapped), like PlantState.rpy

Defaults (docs/equations.md §0.7): 25 Hz (web cameras), σ_ξ = 0.02 m, σ_η = 1° = 0.017453 rad, no bias, no
latency. With ``latency_s > 0`` a sample taken at t is released by the suite at the first poll with
time >= t + latency_s. Samples are lost with probability ``dropout_prob`` and during ``outages``.

``values`` order: (x, y, z) [m] in K_E, then (Φ, Θ, Ψ) [rad].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from qsim.plant.base import PlantState
from qsim.sensors.tachometer import _sample_entry
from qsim.sensors.base import (
    Measurement, NormalBlock, SensorConfig, cfg, dropout_threshold, finite_values, in_outage, register,
)

_new = tuple.__new__  # Measurement(...) without the namedtuple's Python-level constructor

__all__ = ["VisionConfig", "Vision"]


@dataclass(frozen=True)
class VisionConfig(SensorConfig):
    sensor = "vision"
    noise_fields: ClassVar[tuple[str, ...]] = ("position_noise_std", "attitude_noise_std")  # scaled by Scenario.noise_scale

    rate_hz: float = cfg(25.0, "Hz", "positive", "camera frame rate (docs/equations.md §0.7)")
    position_noise_std: float = cfg(0.02, "m", "nonneg", "σ_ξ, position noise std (§0.7, Table 4)")
    attitude_noise_std: float = cfg(math.radians(1.0), "rad", "nonneg", "σ_η, attitude noise std (§0.7, Table 4)")
    position_bias: tuple[float, float, float] = cfg((0.0, 0.0, 0.0), "m", "finite", "constant position offset", n=3)
    attitude_bias: tuple[float, float, float] = cfg((0.0, 0.0, 0.0), "rad", "finite", "constant attitude offset", n=3)


@register("vision")
class Vision:
    kind = "pose"  # the measurement kind estimators ask for (qsim.estimation.api): position ζ (K_E) [m] and attitude η [rad]
    trusted = True  # measure() sets Measurement.valid from finite_values, with fields' length
    config_cls = VisionConfig
    fields = ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad")

    def __init__(self, config: VisionConfig | None = None) -> None:
        self.config = config if config is not None else VisionConfig()
        c = self.config
        self.rate_hz = c.rate_hz
        self.latency_s = c.latency_s
        self._s = (c.position_noise_std, c.attitude_noise_std)
        self._b = c.position_bias + c.attitude_bias
        self._drop_z = dropout_threshold(c.dropout_prob)
        self._noise = NormalBlock(7)  # 3 position, 3 attitude, 1 dropout draw
        self._c = np.array((*self._s, *self._b), dtype=float)  # what vision_sample reads
        self._out = np.zeros(6)
        self._sample = _sample_entry(6)

    def reset(self) -> None:
        self._noise.clear()

    def measure(self, state: PlantState, t: float, rng: np.random.Generator) -> Measurement | None:
        nz, i = self._noise.block(rng)
        outages = self.config.outages
        x, y, z = state.position_W.tolist()
        r, p, yw = state.rpy.tolist()
        if not self._sample(nz, i, self._drop_z, bool(outages) and in_outage(outages, t), x, y, z, r, p, yw, self._c,
                            self._out):
            return None
        vals = tuple(self._out.tolist())
        return _new(Measurement, (t, t + self.latency_s, "vision", vals, finite_values(vals)))
