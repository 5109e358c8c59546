"""Axis labels for the campaign figures: a metric or a swept key as a name with its unit, instead of
the raw key, and a display scale so that millimetres read as millimetres (``position_rms_m`` 0.032 →
"tracking error RMS ‖ζ − ζ_d‖ [mm]" 32).

:func:`metric_axis` and :func:`key_axis` return ``(label, scale)``; a value is drawn as ``value * scale``.
"""

from __future__ import annotations

import math
from typing import Iterable

__all__ = ["metric_axis", "key_axis", "metric_name"]

# short names of the summary metrics (the full descriptions are qsim.summary.SUMMARY_FIELDS)
_NAMES = {
    "position_rms_m": "tracking error RMS ‖ζ − ζ_d‖",
    "position_max_m": "max tracking error ‖ζ − ζ_d‖",
    "yaw_rms_rad": "yaw tracking error RMS |Ψ − Ψ_d|",
    "final_position_error_m": "final distance to the last waypoint",
    "final_yaw_error_rad": "final yaw error",
    "settling_time_s": "settling time (within 1 cm)",
    "waypoints_reached": "waypoints reached",
    "max_tilt_rad": "max tilt",
    "saturation_fraction": "fraction of samples with a motor at its limit",
    "crashed": "crashed",
    "tracking_failed": "tracking failed (crash or max error > tracking_fail_m)",
    "est_position_rms_m": "position estimate error RMS ‖ζ̂ − ζ‖",
    "est_velocity_rms_mps": "velocity estimate error RMS ‖ζ̇̂ − ζ̇‖",
    "est_attitude_rms_rad": "attitude estimate error RMS ‖η̂ − η‖",
    "gyro_bias_error_radps": "final gyro bias error ‖b̂_ω − b_ω‖",
    "accel_bias_error_mps2": "final accelerometer bias error ‖b̂_a − b_a‖",
    "nees_mean_ekf1": "run-mean NEES of EKF1 (6 states)",
    "nees_mean_ekf2": "run-mean NEES of EKF2 (9 states)",
    "nis_mean_ekf1": "mean NIS of EKF1's vision updates (3 if consistent)",
    "nis_mean_ekf2": "mean NIS of EKF2's vision updates (3 if consistent)",
    "vision_dropout_s": "vision lost",
    "dropout_recovery_s": "recovery after the vision outage",
    "real_time_factor": "real-time factor",
    "wall_time_s": "wall time",
}

_KEYS = {
    "noise_scale": ("sensor noise scale", "× Table 4 std"),
    "filter_pole": ("reference filter pole p_W", "rad/s"),
    "controller": ("controller", ""),
    "params": ("parameter set", ""),
    "plant": ("plant", ""),
    "duration": ("duration", "s"),
    "control_dt": ("control period", "s"),
    "physics_dt": ("physics step", "s"),
    "tilt_limit_deg": ("roll/pitch reference limit", "deg"),
    "tracking_fail_m": ("tracking failure threshold", "m"),
    "control_delay_s": ("control delay after sampling", "s"),
    "precision": ("precision", ""),
}

_SENSOR = {"imu": "IMU", "vision": "vision", "tachometer": "tachometer", "motors": "motor"}

_SUFFIX_UNITS = (("_mps2", "m/s²"), ("_radps", "rad/s"), ("_mps", "m/s"), ("_rad", "rad"), ("_deg", "deg"),
                 ("_hz", "Hz"), ("_ms", "ms"), ("_m", "m"), ("_s", "s"), ("_V", "V"))

# a unit and the smaller one its values read better in, when they are all below `below`
_SMALLER = {"m": ("mm", 1e3, 1.0), "rad": ("mrad", 1e3, 0.5), "m/s": ("mm/s", 1e3, 1.0),
            "rad/s": ("mrad/s", 1e3, 0.5), "s": ("ms", 1e3, 1.0), "m/s²": ("mm/s²", 1e3, 0.1)}


def _unit_from_suffix(key: str) -> str:
    for suffix, unit in _SUFFIX_UNITS:
        if key.endswith(suffix):
            return unit
    return ""


def _scaled(unit: str, values: Iterable) -> tuple[str, float]:
    xs = [abs(float(v)) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)
          and math.isfinite(v)]
    if unit in _SMALLER and xs and max(xs) > 0:
        small, scale, below = _SMALLER[unit]
        if max(xs) < below:
            return small, scale
    return unit, 1.0


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def metric_name(metric: str) -> str:
    """A short name of ``metric`` (its key when qsim has none)."""
    if metric in _NAMES:
        return _NAMES[metric]
    from qsim.summary import SUMMARY_FIELDS

    if metric in SUMMARY_FIELDS:
        return SUMMARY_FIELDS[metric][1]
    return metric


def metric_axis(metric: str, values: Iterable = ()) -> tuple[str, float]:
    """Label and display scale for a metric axis, given the values to be drawn."""
    from qsim.summary import SUMMARY_FIELDS

    unit = SUMMARY_FIELDS[metric][0] if metric in SUMMARY_FIELDS else _unit_from_suffix(metric)
    unit, scale = _scaled(unit, values)
    return _label(metric_name(metric), unit), scale


def key_axis(key: str, values: Iterable = ()) -> tuple[str, float]:
    """Label and display scale for a swept key (``noise_scale``, ``params.vehicle.m``,
    ``links.imu.latency_s``, ...)."""
    parts = key.split(".")
    if key in _KEYS:
        name, unit = _KEYS[key]
    elif parts[0] in ("params", "controller_params") and len(parts) == 3:
        name, unit = _param_field(parts[1], parts[2])
        if parts[0] == "controller_params":
            name = f"controller's model: {name}"
    elif parts[0] == "links" and len(parts) == 3:
        name, unit = (f"{_SENSOR.get(parts[1], parts[1])} link {parts[2].removesuffix('_s').replace('_', ' ')}",
                      _unit_from_suffix(parts[2]))
    elif parts[0] == "sensors" and len(parts) == 3:
        name, unit = (f"{_SENSOR.get(parts[1], parts[1])} {parts[2].removesuffix('_s').replace('_', ' ')}",
                      _unit_from_suffix(parts[2]))
    elif parts[0] == "estimator" and len(parts) == 2:
        name, unit = f"estimator {parts[1].replace('_', ' ')}", _unit_from_suffix(parts[1])
    else:
        name, unit = key, _unit_from_suffix(key)
    unit, scale = _scaled(unit, values) if unit != "× Table 4 std" else (unit, 1.0)
    return _label(name, unit), scale


def _param_field(group: str, field: str) -> tuple[str, str]:
    import dataclasses

    from qsim.params import QuadParams

    p = QuadParams()
    obj = getattr(p, group, None)
    if obj is not None and dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            if f.name == field:
                return f"{group}.{field}", f.metadata.get("unit", "")
    return f"{group}.{field}", ""
