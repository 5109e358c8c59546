"""The result's declared series: name, width, unit, frame, description.

The loop's own series are :data:`LOOP` (their widths are :data:`qsim.sim.SERIES`, the block layout); a block
that adds series declares them the same way (a controller's ``series``, :data:`qsim.estimation.loop.SERIES`), and
:func:`result_schema` joins them in column order, offsets computed. ``Result.schema`` holds it; the recorder
logs every declared series that is not one of the loop's own under ``timeseries/plugins/NAME`` with its unit, so
a plugin's diagnostics appear in the recording without touching ``viz/``.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["SeriesSpec", "LOOP", "result_schema"]


class SeriesSpec(NamedTuple):
    name: str
    width: int
    unit: str
    frame: str
    description: str
    columns: tuple[int, int] = (0, 0)  # [first, end) in the result's block
    block: str = "loop"  # who declared it


# name: (unit, frame, description); widths are qsim.sim.SERIES
LOOP = {
    "t": ("s", "", "time of the control sample"),
    "position": ("m", "K_E", "ζ"),
    "velocity": ("m/s", "K_E", "ζ̇"),
    "rpy": ("rad", "", "η = (Φ, Θ, Ψ), Ψ continuous"),
    "omega_B": ("rad/s", "K_H", "body rates ω"),
    "rotor_speeds": ("rad/s", "", "Ω₁…Ω₄"),
    "ref_position": ("m", "K_E", "ξ_d (reference filter)"),
    "ref_velocity": ("m/s", "K_E", "ξ̇_d"),
    "ref_acceleration": ("m/s²", "K_E", "ξ̈_d"),
    "ref_yaw": ("rad", "", "Ψ_d"),
    "target": ("m, rad", "K_E", "the path tracker's target (x, y, z, Ψ)"),
    "u_volts": ("V", "", "motor voltages after saturation"),
    "omega_d": ("rad/s", "", "desired rotor speeds Ω_d"),
    "lift": ("N", "K_H", "lift f"),
    "torques": ("N m", "K_H", "body torques T"),
    "rpy_d": ("rad", "", "attitude reference (Φ_d, Θ_d, Ψ_d)"),
    "saturated": ("", "", "1 when a motor voltage was clipped"),
    "est_position": ("m", "K_E", "ζ̂"),
    "est_velocity": ("m/s", "K_E", "ζ̇̂"),
    "est_rpy": ("rad", "", "η̂"),
    "est_gyro_bias": ("rad/s", "K_S", "ω̂_s,b (EKF1)"),
    "est_accel_bias": ("m/s²", "K_S", "â_s,b (EKF2)"),
    "gyro_bias": ("rad/s", "K_S", "true gyro bias"),
    "accel_bias": ("m/s²", "K_S", "true accelerometer bias"),
    "ekf1_std": ("rad, rad/s", "", "√diag Σ of EKF1: η, gyro bias"),
    "ekf2_std": ("m/s, m/s², m", "K_H, K_S, K_E", "√diag Σ of EKF2: v, accel bias, ζ"),
    "ekf1_innovation": ("rad", "", "y − η̂⁻ at a vision update"),
    "ekf2_innovation": ("m", "K_E", "y − ζ̂⁻ at a vision update"),
    "ekf1_innovation_std": ("rad", "", "√diag S of EKF1's innovation"),
    "ekf2_innovation_std": ("m", "K_E", "√diag S of EKF2's innovation"),
    "ekf1_nis": ("", "", "νᵀS⁻¹ν of EKF1 at a vision update"),
    "ekf2_nis": ("", "", "νᵀS⁻¹ν of EKF2 at a vision update"),
    "vision_fused": ("", "", "1 when a vision sample was fused"),
    "nees_ekf1": ("", "", "eᵀΣ⁻¹e of EKF1 (6 when consistent)"),
    "nees_ekf2": ("", "", "eᵀΣ⁻¹e of EKF2 (9 when consistent)"),
    "wind": ("m/s", "K_E", "wind velocity at the vehicle"),
    "airspeed": ("m/s", "", "‖ζ̇ − w‖"),
    "drag_force": ("N", "K_E", "body and rotor drag"),
    "thrust_change": ("N", "", "Σ (T_i − b Ω_i²) from inflow and ground effect"),
}


def result_schema(columns: dict[str, tuple[int, int]], declared: dict[str, tuple] | None = None,
                  block: str = "plugin") -> dict[str, SeriesSpec]:
    """``{name: SeriesSpec}`` in column order: the loop's series (units from :data:`LOOP`; a series some block
    added without declaring it gets empty unit and description) and the ``declared`` ones
    (``{name: (width, unit, frame, description)}``)."""
    declared = dict(declared or {})
    out = {}
    for name, (c0, c1) in sorted(columns.items(), key=lambda kv: kv[1][0]):
        if name in declared:
            _, unit, frame, doc = (tuple(declared[name]) + ("", "", ""))[:4]
            out[name] = SeriesSpec(name, c1 - c0, unit, frame, doc, (c0, c1), block)
        else:
            unit, frame, doc = LOOP.get(name, ("", "", ""))
            out[name] = SeriesSpec(name, c1 - c0, unit, frame, doc, (c0, c1), "loop")
    return out
