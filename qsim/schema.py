"""The result's declared series: name, width, unit, frame, description.

The loop's own series are :data:`LOOP` (their widths are :data:`qsim.sim.SERIES`, the block layout); a block
that adds series declares them the same way (a controller's ``series``, :data:`qsim.estimation.loop.SERIES`), and
:func:`result_schema` joins them in column order, offsets computed. ``Result.schema`` holds it; the recorder
logs every declared series that is not one of the loop's own under ``timeseries/plugins/NAME`` with its unit, so
a plugin's diagnostics appear in the recording without touching ``viz/``.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["SeriesSpec", "LOOP", "COMPONENTS", "result_schema", "column_units", "components", "label", "describe"]


class SeriesSpec(NamedTuple):
    name: str
    width: int
    unit: str
    frame: str
    description: str
    columns: tuple[int, int] = (0, 0)  # [first, end) in the result's block
    block: str = "loop"  # who declared it
    names: tuple[str, ...] = ()  # one name per column for legends ("x", "y", "z"); () = "name[j]"

    def component_names(self) -> tuple[str, ...]:
        """The name of each column for a legend: the declared ones, else ``name[j]`` (``name`` for one column)."""
        return self.names if len(self.names) == self.width else _numbered(self.name, self.width)

    def column_units(self) -> tuple[str, ...]:
        """The unit of each column: ``unit`` holds one unit for all, one per column ("m, m, m, rad"), or one per
        equal group of columns ("m/s, m/s², m" over 9 columns: 3 each)."""
        return column_units(self.unit, self.width, self.name)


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
    "target": ("m, m, m, rad", "K_E", "the path tracker's target (x, y, z, Ψ)"),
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
    "cov_attitude": ("rad²", "", "Σ of EKF1 over η (3×3, row-major)"),
    "cov_gyro_bias": ("rad²/s²", "K_S", "Σ of EKF1 over the gyro bias (3×3, row-major)"),
    "cov_velocity": ("m²/s²", "K_H", "Σ of EKF2 over v (3×3, row-major)"),
    "cov_accel_bias": ("m²/s⁴", "K_S", "Σ of EKF2 over the accelerometer bias (3×3, row-major)"),
    "cov_position": ("m²", "K_E", "Σ of EKF2 over ζ (3×3, row-major)"),
    "nees_attitude": ("", "", "eᵀΣ⁻¹e of EKF1's attitude block (3 when consistent)"),
    "nees_gyro_bias": ("", "", "eᵀΣ⁻¹e of EKF1's gyro-bias block (3 when consistent)"),
    "nees_velocity": ("", "", "eᵀΣ⁻¹e of EKF2's velocity block (3 when consistent)"),
    "nees_accel_bias": ("", "", "eᵀΣ⁻¹e of EKF2's accelerometer-bias block (3 when consistent)"),
    "nees_position": ("", "", "eᵀΣ⁻¹e of EKF2's position block (3 when consistent)"),
}

_XYZ = ("x", "y", "z")
_RPY = ("roll Φ", "pitch Θ", "yaw Ψ")
# name: the column names of a series (legends); a declared series may give its own (a fifth element)
COMPONENTS = {
    "position": _XYZ, "velocity": _XYZ, "rpy": _RPY, "omega_B": _XYZ,
    "rotor_speeds": ("Ω1", "Ω2", "Ω3", "Ω4"), "u_volts": ("u1", "u2", "u3", "u4"), "omega_d": ("Ω1,d", "Ω2,d", "Ω3,d", "Ω4,d"),
    "ref_position": _XYZ, "ref_velocity": _XYZ, "ref_acceleration": _XYZ, "target": ("x", "y", "z", "yaw Ψ"),
    "torques": _XYZ, "rpy_d": _RPY,
    "est_position": _XYZ, "est_velocity": _XYZ, "est_rpy": _RPY, "est_gyro_bias": _XYZ, "est_accel_bias": _XYZ,
    "gyro_bias": _XYZ, "accel_bias": _XYZ,
    "ekf1_std": _RPY + ("gyro bias x", "gyro bias y", "gyro bias z"),
    "ekf2_std": ("v x", "v y", "v z", "accel bias x", "accel bias y", "accel bias z", "x", "y", "z"),
    "ekf1_innovation": _RPY, "ekf2_innovation": _XYZ, "ekf1_innovation_std": _RPY, "ekf2_innovation_std": _XYZ,
    "wind": _XYZ, "drag_force": _XYZ,
    # the protocol estimator block's series (qsim.estimation.loop.SERIES), when it does not name them
    "est_std": _XYZ + ("ẋ", "ẏ", "ż") + _RPY,
}


def _numbered(name: str, width: int) -> tuple[str, ...]:
    return (name,) if width == 1 else tuple(f"{name}[{j}]" for j in range(width))


def components(schema: dict, name: str, width: int | None = None) -> tuple[str, ...]:
    """The column names of series ``name`` for a legend: the schema's (declared or :data:`COMPONENTS`), else
    ``name[j]``. ``width``: the number of columns when the schema does not have the series."""
    spec = schema.get(name) if schema else None
    if spec is not None:
        return spec.component_names()
    known = COMPONENTS.get(name, ())
    if width is None:
        width = len(known) or 1
    return known if len(known) == width else _numbered(name, width)


def result_schema(columns: dict[str, tuple[int, int]], declared: dict[str, tuple] | None = None,
                  block: str = "plugin") -> dict[str, SeriesSpec]:
    """``{name: SeriesSpec}`` in column order: the loop's series (units from :data:`LOOP`; a series some block
    added without declaring it gets empty unit and description) and the ``declared`` ones
    (``{name: (width, unit, frame, description[, column names])}``; without names, :data:`COMPONENTS`' if it
    has the series)."""
    declared = dict(declared or {})
    out = {}
    for name, (c0, c1) in sorted(columns.items(), key=lambda kv: kv[1][0]):
        if name in declared:
            _, unit, frame, doc, names = (tuple(declared[name]) + ("", "", "", ()))[:5]
            column_units(unit, c1 - c0, f"series {name!r}")  # a unit string that fits no column rule fails here
            if names:
                names = tuple(names)
                if len(names) != c1 - c0 or not all(isinstance(x, str) for x in names):
                    raise ValueError(f"series {name!r}: expected {c1 - c0} column names (strings), got {names!r}")
            else:
                names = COMPONENTS.get(name, ()) if len(COMPONENTS.get(name, ())) == c1 - c0 else ()
            out[name] = SeriesSpec(name, c1 - c0, unit, frame, doc, (c0, c1), block, names)
        else:
            unit, frame, doc = LOOP.get(name, ("", "", ""))
            names = COMPONENTS.get(name, ())
            out[name] = SeriesSpec(name, c1 - c0, unit, frame, doc, (c0, c1), "loop",
                                   names if len(names) == c1 - c0 else ())
    return out


def column_units(unit: str, width: int, name: str = "series") -> tuple[str, ...]:
    """Per-column units of a declared ``unit`` string (see :meth:`SeriesSpec.column_units`); a string that fits
    neither rule is a ``ValueError`` naming the series."""
    parts = [u.strip() for u in unit.split(",")] if unit else [""]
    if len(parts) == 1:
        return (parts[0],) * width
    if width % len(parts):
        raise ValueError(f"{name}: unit {unit!r} has {len(parts)} parts for {width} columns; expected one unit, "
                         f"one per column or one per equal group of columns")
    return tuple(u for u in parts for _ in range(width // len(parts)))


def label(schema: dict, name: str, column: int = 0, symbol: str | None = None) -> str:
    """An axis label from the schema: ``symbol`` (default the series name) and the column's unit in brackets
    (none for a dimensionless series). Series the schema does not have take :data:`LOOP`'s unit."""
    spec = schema.get(name) if schema else None
    if spec is not None:
        unit = spec.column_units()[column]
    else:
        unit = column_units(LOOP.get(name, ("",))[0], column + 1, name)[column]
    unit = "" if unit in ("", "-") else unit
    return f"{symbol or name} [{unit}]" if unit else (symbol or name)


def describe(schema: dict) -> dict[str, dict]:
    """The schema as plain data for a JSON summary: ``{name: {width, unit, frame, description, columns, block}}``."""
    return {name: {"width": s.width, "unit": s.unit, "units": list(s.column_units()), "frame": s.frame,
                   "description": s.description, "columns": list(s.columns), "block": s.block,
                   "components": list(s.component_names())}
            for name, s in schema.items()}
