"""Rotor tachometers: the four rotor speeds Ω_i relative to the frame (docs/equations.md §0.7, at the control rate).

    Ω_m,i = Ω_i + b_i + n_i,   n_i ~ N(0, σ_Ω²)

The paper gives no tachometer noise. Assumed default: σ_Ω = 1 rad/s (0.23 % of Ω_h = 441.8 rad/s, about
what a commutation-interval speed estimate of a BLDC driver delivers), no bias, 100 Hz.

``values`` order: (Ω₁, Ω₂, Ω₃, Ω₄) [rad/s], rotor numbering of docs/equations.md §2.1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from qsim.plant.base import PlantState
from qsim.sensors.base import (
    Measurement, NormalBlock, SensorConfig, cfg, dropout_threshold, finite_values, in_outage, register,
)

_new = tuple.__new__  # Measurement(...) without the namedtuple's Python-level constructor

__all__ = ["TachometerConfig", "Tachometer"]


@dataclass(frozen=True)
class TachometerConfig(SensorConfig):
    sensor = "tachometer"
    noise_fields: ClassVar[tuple[str, ...]] = ("noise_std",)  # scaled by Scenario.noise_scale

    rate_hz: float = cfg(100.0, "Hz", "positive", "sample rate = control rate (docs/equations.md §0.7)")
    noise_std: float = cfg(1.0, "rad/s", "nonneg", "speed noise std σ_Ω (assumption, not in the paper)")
    bias: tuple[float, float, float, float] = cfg((0.0, 0.0, 0.0, 0.0), "rad/s", "finite", "constant speed offsets", n=4)


@register("tachometer")
class Tachometer:
    kind = "rotor_speeds"  # the measurement kind estimators ask for (qsim.estimation.api): rotor speeds Ω_i [rad/s]
    trusted = True  # measure() sets Measurement.valid from finite_values, with fields' length
    config_cls = TachometerConfig
    fields = ("omega1_rad_s", "omega2_rad_s", "omega3_rad_s", "omega4_rad_s")

    def __init__(self, config: TachometerConfig | None = None) -> None:
        self.config = config if config is not None else TachometerConfig()
        c = self.config
        self.rate_hz = c.rate_hz
        self.latency_s = c.latency_s
        self._drop_z = dropout_threshold(c.dropout_prob)
        self._noise = NormalBlock(5)  # 4 speeds, 1 dropout draw
        self._c = np.array((c.noise_std, *c.bias), dtype=float)  # what tachometer_sample reads
        self._out = np.zeros(4)
        self._sample = _sample_entry(4)

    def reset(self) -> None:
        self._noise.clear()

    def measure(self, state: PlantState, t: float, rng: np.random.Generator) -> Measurement | None:
        nz, i = self._noise.block(rng)
        outages = self.config.outages
        o1, o2, o3, o4 = state.rotor_speeds.tolist()
        if not self._sample(nz, i, self._drop_z, bool(outages) and in_outage(outages, t), o1, o2, o3, o4, self._c,
                            self._out):
            return None
        vals = tuple(self._out.tolist())
        return _new(Measurement, (t, t + self.latency_s, "tachometer", vals, finite_values(vals)))


def _sample_entry(values: int):
    """The compiled sample of a sensor with ``values`` readings (4: the tachometer's, 6: the camera's), its entry
    point loaded once; interpreted, the function itself."""
    from qsim import _jit
    from qsim.sensors import _kernels

    fn = _kernels.tachometer_sample if values == 4 else _kernels.vision_sample
    return fn if _jit.jit_disabled() else _jit.entry(fn, _kernels.sample_signature(values))
