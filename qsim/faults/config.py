"""Fault schedules as data: ``Scenario.faults`` → validated :class:`FaultConfig` (light: no numpy at import).

A scenario's ``faults`` table has one sub-table per fault (``--set faults.GROUP.FIELD=VALUE``)::

    faults.motor.kind = "loss"        # "loss" (k_u × factor), "out" (u = 0 V), "stuck" (u held at voltage_V)
    faults.motor.motor = 2            # rotor 1..4 (docs/equations.md §2.1 numbering)
    faults.motor.factor = 0.7         # loss of effectiveness: k_u becomes factor · k_u from time_s on
    faults.motor.time_s = 5           # onset [s]
    faults.battery.capacity_Ah = 0.3  # the supply follows a pack model (see qsim.faults.battery)
    faults.payload.mass_kg = 0.2      # a payload picked up (> 0) or dropped (< 0) at time_s ...
    faults.payload.offset_m = [0.05, 0, 0]   # ... at this point of K_H (the CoM moves)
    faults.imbalance.offset_m = 2e-4  # rotor CoM off its axis by e [m]
    faults.imu.accel_bias_step = [0.2, 0, 0]   # sensor faults from time_s on (IMU and vision)
    faults.vision.outlier_prob = 0.05
    faults.threshold_m = 0.1          # tracking-error threshold the summary reports against

Every onset must be a whole multiple of the physics step (the plant switches exactly then). Errors are one
line naming the field (``faults.motor.factor: expected ...``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

__all__ = ["FaultConfig", "parse_faults", "GROUPS"]

_INF = math.inf


def _num(key: str, v, lo=-_INF, hi=_INF, lo_open=False, hi_open=False, what="a number") -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
        raise ValueError(f"faults.{key}: expected {what}, got {v!r}")
    v = float(v)
    if (v < lo or (lo_open and v == lo)) or (v > hi or (hi_open and v == hi)):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"faults.{key}: expected {what} in {lb}{lo:g}, {hi:g}{rb}, got {v!r}")
    return v


def _vec3(key: str, v) -> tuple[float, float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValueError(f"faults.{key}: expected 3 numbers, got {v!r}")
    out = tuple(_num(key, x, what="finite numbers") for x in v)
    if not all(math.isfinite(x) for x in out):
        raise ValueError(f"faults.{key}: expected finite numbers, got {v!r}")
    return out  # type: ignore[return-value]


def _int(key: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or not lo <= v <= hi:
        raise ValueError(f"faults.{key}: expected an integer in {lo}..{hi}, got {v!r}")
    return int(v)


@dataclass(frozen=True)
class MotorFault:
    kind: str = "loss"
    motor: int = 1
    factor: float = 0.5
    voltage_V: float | None = None  # stuck: None = the voltage commanded at the onset
    time_s: float = 0.0


@dataclass(frozen=True)
class BatteryFault:
    """A LiPo pack: ``cells`` in series, OCV(SoC) per cell from :data:`qsim.faults.battery.LIPO_OCV`."""
    cells: int = 6
    capacity_Ah: float = 2.2
    soc0: float = 1.0
    resistance_ohm: float = 0.05  # the whole pack's internal resistance
    esc_efficiency: float = 1.0   # pack power = Σ motor electrical power / esc_efficiency


@dataclass(frozen=True)
class PayloadFault:
    mass_kg: float = 0.0
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    time_s: float = 0.0


@dataclass(frozen=True)
class ImbalanceFault:
    rotor: int = 1
    offset_m: float = 0.0  # e: the rotor's CoM off its spin axis [m]
    time_s: float = 0.0


@dataclass(frozen=True)
class ImuFault:
    gyro_bias_step: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_bias_step: tuple[float, float, float] = (0.0, 0.0, 0.0)
    time_s: float = 0.0
    gyro_range_radps: float = _INF   # |ω_m| saturates here (per axis)
    accel_range_mps2: float = _INF   # |a_m| saturates here (per axis)


@dataclass(frozen=True)
class VisionFault:
    outlier_prob: float = 0.0   # per sample
    outlier_m: float = 1.0      # outlier size: every position axis is offset by ±outlier_m (random signs)
    latency_spike_prob: float = 0.0  # per sample
    latency_spike_s: float = 0.0     # extra latency of a spiking sample
    time_s: float = 0.0


GROUPS = {"motor": MotorFault, "battery": BatteryFault, "payload": PayloadFault, "imbalance": ImbalanceFault,
          "imu": ImuFault, "vision": VisionFault}


@dataclass(frozen=True)
class FaultConfig:
    motor: MotorFault | None = None
    battery: BatteryFault | None = None
    payload: PayloadFault | None = None
    imbalance: ImbalanceFault | None = None
    imu: ImuFault | None = None
    vision: VisionFault | None = None
    threshold_m: float = 0.1
    extra: dict = field(default_factory=dict)

    @property
    def plant_faults(self) -> bool:
        return any(g is not None for g in (self.motor, self.battery, self.payload, self.imbalance))

    @property
    def sensor_faults(self) -> bool:
        return self.imu is not None or self.vision is not None

    def onsets(self) -> list[tuple[float, str]]:
        """(time, name) of each scheduled fault, in time order."""
        out = []
        for name in ("motor", "payload", "imbalance", "imu", "vision"):
            g = getattr(self, name)
            if g is not None:
                out.append((g.time_s, name))
        if self.battery is not None:
            out.append((0.0, "battery"))
        return sorted(out)


def _onset(key: str, v, physics_dt: float) -> float:
    t = _num(key, v, 0.0, what="a non-negative time in s")
    r = t / physics_dt
    if abs(r - round(r)) > 1e-6:
        raise ValueError(f"faults.{key}: expected a whole multiple of physics_dt = {physics_dt} s, got {t}")
    return t


def parse_faults(spec: Mapping[str, Any], physics_dt: float = 1e-3) -> FaultConfig:
    """Validate a scenario's ``faults`` table."""
    if not isinstance(spec, Mapping):
        raise ValueError(f"faults: expected a table of fault tables (motor, battery, ...), got {spec!r}")
    kw: dict[str, Any] = {}
    for name, sub in spec.items():
        if name == "threshold_m":
            kw["threshold_m"] = _num("threshold_m", sub, 0.0, lo_open=True, what="a positive distance in m")
            continue
        cls = GROUPS.get(name)
        if cls is None:
            raise ValueError(f"faults: unknown fault {name!r}, expected one of {', '.join(GROUPS)} or threshold_m")
        if not isinstance(sub, Mapping):
            raise ValueError(f"faults.{name}: expected a table of settings, got {sub!r}")
        allowed = list(cls.__dataclass_fields__)
        vals: dict[str, Any] = {}
        for f, v in sub.items():
            key = f"{name}.{f}"
            if f not in allowed:
                raise ValueError(f"faults.{name}: unknown key {f!r}, expected one of {', '.join(allowed)}")
            if f == "time_s":
                vals[f] = _onset(key, v, physics_dt)
            elif f == "kind":
                if v not in ("loss", "out", "stuck"):
                    raise ValueError(f"faults.{key}: expected 'loss', 'out' or 'stuck', got {v!r}")
                vals[f] = v
            elif f in ("motor", "rotor"):
                vals[f] = _int(key, v, 1, 4)
            elif f == "cells":
                vals[f] = _int(key, v, 1, 24)
            elif f == "factor":
                vals[f] = _num(key, v, 0.0, 1.0, what="a fraction")
            elif f == "voltage_V":
                vals[f] = None if v is None else _num(key, v, 0.0, what="a voltage ≥ 0 in V")
                if vals[f] is not None and not math.isfinite(vals[f]):
                    raise ValueError(f"faults.{key}: expected a finite voltage, got {v!r}")
            elif f in ("soc0", "esc_efficiency"):
                vals[f] = _num(key, v, 0.0, 1.0, lo_open=True, what="a fraction")
            elif f in ("capacity_Ah",):
                vals[f] = _num(key, v, 0.0, 1e6, lo_open=True, what="a positive capacity in Ah")
            elif f == "resistance_ohm":
                vals[f] = _num(key, v, 0.0, 100.0, what="a resistance ≥ 0 in Ω")
            elif f == "mass_kg":
                vals[f] = _num(key, v, -1e3, 1e3, what="a mass in kg (negative: dropped)")
            elif f in ("offset_m",) and name == "imbalance":
                vals[f] = _num(key, v, 0.0, 0.05, what="a distance ≥ 0 in m")
            elif f in ("offset_m", "gyro_bias_step", "accel_bias_step"):
                vals[f] = _vec3(key, v)
            elif f in ("gyro_range_radps", "accel_range_mps2"):
                vals[f] = _num(key, v, 0.0, lo_open=True, what="a positive range (inf: none)")
            elif f in ("outlier_prob", "latency_spike_prob"):
                vals[f] = _num(key, v, 0.0, 1.0, what="a probability")
            elif f in ("outlier_m", "latency_spike_s"):
                vals[f] = _num(key, v, 0.0, 1e3, what="a non-negative number")
            else:  # pragma: no cover - every field has a rule above
                raise AssertionError(key)
        g = cls(**vals)
        kw[name] = g
    return FaultConfig(**kw)
