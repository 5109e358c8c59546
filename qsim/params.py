"""Physical parameters of the vehicle and its rotors (paper Table 2).

One source of truth: the analytic model, the MuJoCo plant (which rewrites the MJCF's masses,
inertias and geometry from these values at load time) and the controller's nominal model all
read a :class:`QuadParams`. The plant and the controller each hold their own instance, so a
controller can be given a model that differs from the plant.

Two named sets (docs/equations.md §0.3):

* ``paper`` (default): Table 2 exactly as printed, d = 1.759e-6 and k_Ω,2 = 0.005.
* ``coherent``: d = I_r·k_Ω,2 (= 2.813e-7 N m s²), the physically consistent variant. Table 2's d
  and I_r·k_Ω,2 describe the same rotor drag torque and disagree by 6.25× (erratum E30).

Overrides come from a dict (nested ``{"vehicle": {"m": 1.5}}`` or dotted ``{"vehicle.m": 1.5}``)
or a TOML file with ``[vehicle]``, ``[rotor]``, ``[imu]`` tables and an optional top-level
``base = "paper" | "coherent"``. Every value is validated; a bad one raises ``ValueError`` naming
the field, what was expected and what was received.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

__all__ = [
    "VehicleParams",
    "RotorParams",
    "ImuMount",
    "QuadParams",
    "PARAMETER_SETS",
    "SPIN",
    "ROTOR_POSITIONS_UNIT",
    "load_params",
]

# Rotor spin directions s_i (docs/equations.md §2.1): +1 = counter-clockwise seen from above
# (angular velocity along +z_B). Rotors 1 and 3 CCW, 2 and 4 CW; this is what the T₃ row of eq. (8) implies.
SPIN: tuple[int, int, int, int] = (1, -1, 1, -1)
# Rotor positions in K_H divided by the arm length l ("+" layout): 1 front (+x), 2 right (−y), 3 rear, 4 left.
ROTOR_POSITIONS_UNIT: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.0, 0.0),
    (0.0, -1.0, 0.0),
    (-1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
)

_POSITIVE = "positive"
_NONNEG = "non-negative"
_ANY = "finite"


def _f(default: Any, unit: str, check: str, doc: str, bound: float | None = None):
    """A parameter field; ``bound``: the sane limit of |value| (physically absurd beyond it, rejected)."""
    return field(default=default, metadata={"unit": unit, "check": check, "doc": doc, "bound": bound})


@dataclass(frozen=True)
class VehicleParams:
    """Rigid-body parameters of the whole vehicle, rotors included (Table 2)."""

    m: float = _f(1.4, "kg", _POSITIVE, "total mass, rotors included (Table 2); at most 1000 kg", 1e3)
    g: float = _f(9.81, "m/s^2", _POSITIVE, "gravitational acceleration; gravity acts along −z_E; at most 100 m/s²", 100.0)
    l: float = _f(0.23, "m", _POSITIVE, "arm length, CoG to rotor axis (Table 2); at most 10 m", 10.0)
    Ix: float = _f(1.32e-2, "kg m^2", _POSITIVE, "principal inertia about x_B at the CoG (Table 2); at most 1000 kg m²", 1e3)
    Iy: float = _f(1.32e-2, "kg m^2", _POSITIVE, "principal inertia about y_B at the CoG (Table 2); at most 1000 kg m²", 1e3)
    Iz: float = _f(2.33e-2, "kg m^2", _POSITIVE, "principal inertia about z_B at the CoG (Table 2); at most 1000 kg m²", 1e3)
    Kt: tuple[float, float, float] = _f(
        (0.1, 0.1, 0.15), "N s/m", _NONNEG, "translational friction K_t, F_a = −K_t v_B (Table 2)"
    )
    Kr: tuple[float, float, float] = _f(
        (0.1, 0.1, 0.15), "N m s/rad", _NONNEG, "rotational friction K_r, T_a = −K_r ω_B (Table 2)"
    )


@dataclass(frozen=True)
class RotorParams:
    """Rotor aerodynamics and BLDC motor model, eq. (8) and (14) (Table 2)."""

    b: float = _f(1.759e-5, "N s^2/rad^2", _POSITIVE, "thrust coefficient, f_i = b Ω_i² (Table 2)")
    d: float = _f(1.759e-6, "N m s^2/rad^2", _NONNEG, "drag-torque coefficient, d Ω_i² (Table 2)")
    Ir: float = _f(5.626e-5, "kg m^2", _POSITIVE, "rotor + motor-bell spin inertia I_r (Table 2)")
    k_omega0: float = _f(94.37, "rad/s^2", _NONNEG, "motor friction term k_Ω,0 of eq. (14) (Table 2)")
    k_omega1: float = _f(3.02, "1/s", _NONNEG, "motor back-EMF term k_Ω,1 of eq. (14) (Table 2)")
    k_omega2: float = _f(0.005, "1/rad", _NONNEG, "motor load term k_Ω,2 of eq. (14) (Table 2)")
    k_u: float = _f(139.44, "rad/(s^2 V)", _POSITIVE, "motor input gain k_u of eq. (14) (Table 2, unit per E29)")
    u_min: float = _f(0.0, "V", _ANY, "lowest motor voltage the driver delivers (docs/equations.md §0.5); within ±1000 V", 1e3)
    u_max: float = _f(24.0, "V", _ANY, "highest motor voltage the driver delivers (docs/equations.md §0.5); within ±1000 V", 1e3)
    mass: float = _f(
        0.03, "kg", _POSITIVE,
        "mass of one spinning rotor body in the MJCF (not in Table 2; part of m, used only to split m and I)",
    )
    I_perp: float = _f(
        3.0e-5, "kg m^2", _POSITIVE,
        "transverse inertia of one rotor body about its centre (not in Table 2; part of I_x, I_y, I_z)",
    )


@dataclass(frozen=True)
class ImuMount:
    """Where the IMU sits on the frame (docs/equations.md §0.7): x_H = A_s x_S, A_s = R_z R_y R_x."""

    position_B: tuple[float, float, float] = _f(
        (0.02, -0.01, 0.03), "m", _ANY, "lever arm p_s of the IMU from the CoG, in K_H"
    )
    rpy: tuple[float, float, float] = _f(
        (math.radians(1.0), math.radians(0.5), math.radians(2.0)), "rad", _ANY,
        "mounting misalignment of K_S in K_H as Z-Y-X angles (roll, pitch, yaw)",
    )


@dataclass(frozen=True)
class QuadParams:
    """All physical parameters of one vehicle. Build with :func:`load_params` to validate overrides."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    rotor: RotorParams = field(default_factory=RotorParams)
    imu: ImuMount = field(default_factory=ImuMount)
    name: str = "paper"

    def __post_init__(self) -> None:
        _validate(self)

    # Derived quantities (docs/equations.md §4).
    @property
    def hover_speed(self) -> float:
        """Ω_h = √(m g / 4 b) [rad/s]."""
        return math.sqrt(self.vehicle.m * self.vehicle.g / (4.0 * self.rotor.b))

    def equilibrium_voltage(self, omega: float) -> float:
        """Voltage [V] that holds a rotor at speed ``omega`` [rad/s] by eq. (14)."""
        r = self.rotor
        return (r.k_omega0 + r.k_omega1 * omega + r.k_omega2 * omega * omega) / r.k_u

    @property
    def hover_voltage(self) -> float:
        """u_h from eq. (14) at Ω_h [V]."""
        return self.equilibrium_voltage(self.hover_speed)

    @property
    def inertia(self) -> tuple[float, float, float]:
        v = self.vehicle
        return (v.Ix, v.Iy, v.Iz)

    def replace(self, **groups: Mapping[str, Any]) -> "QuadParams":
        """Copy with some fields of some groups replaced: ``p.replace(rotor={"d": 2.8e-7})``."""
        return _apply(self, _normalise(groups))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PARAMETER_SETS = ("paper", "coherent")
_GROUPS = {"vehicle": VehicleParams, "rotor": RotorParams, "imu": ImuMount}


def load_params(
    base: str = "paper",
    overrides: Mapping[str, Any] | None = None,
    toml_file: str | Path | None = None,
) -> QuadParams:
    """Build a validated :class:`QuadParams`.

    ``base`` is ``"paper"`` or ``"coherent"``; a TOML file may name its own ``base``. Overrides are
    applied TOML first, then ``overrides``. For ``coherent``, d is set to I_r·k_Ω,2 after the other
    overrides (so it follows an overridden I_r or k_Ω,2) unless ``rotor.d`` itself is overridden.
    """
    merged: dict[str, dict[str, Any]] = {}
    if not isinstance(base, str):
        raise ValueError(f"params: expected one of {', '.join(PARAMETER_SETS)}, got {base!r}")
    if overrides is not None and not isinstance(overrides, Mapping):
        raise ValueError(f"params overrides: expected a table (dict) such as {{'vehicle.m': 1.5}}, got {overrides!r}")
    if toml_file is not None and not isinstance(toml_file, (str, Path)):
        raise ValueError(f"parameter file: expected a path to a TOML file, got {toml_file!r}")
    if toml_file is not None:
        path = Path(toml_file)
        if not path.is_file():
            raise ValueError(f"parameter file: expected an existing TOML file, got {str(path)!r}")
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"parameter file {str(path)!r}: malformed TOML ({exc})") from None
        base = data.pop("base", base)
        for g, vals in _normalise(data).items():
            merged.setdefault(g, {}).update(vals)
    for g, vals in _normalise(overrides or {}).items():
        merged.setdefault(g, {}).update(vals)
    if base not in PARAMETER_SETS:
        raise ValueError(f"params: expected one of {', '.join(PARAMETER_SETS)}, got {base!r}")
    p = _apply(QuadParams(name=base), merged)
    if base == "coherent" and "d" not in merged.get("rotor", {}):
        p = _apply(p, {"rotor": {"d": p.rotor.Ir * p.rotor.k_omega2}})
    return p


def _normalise(overrides: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Accept nested and dotted keys; reject unknown groups and fields."""
    out: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if not isinstance(key, str):
            raise ValueError(f"params: expected string keys, got {key!r}")
        if "." in key:
            group, _, name = key.partition(".")
            items = {name: value}
        else:
            group = key
            if not isinstance(value, Mapping):
                raise ValueError(
                    f"params.{key}: expected a table of {group} fields or a dotted key such as "
                    f"'vehicle.m', got {value!r}"
                )
            items = dict(value)
        if group not in _GROUPS:
            raise ValueError(f"params: unknown group {group!r}; expected one of {', '.join(_GROUPS)}")
        known = {f.name for f in fields(_GROUPS[group])}
        for name in items:
            if name not in known:
                raise ValueError(
                    f"params.{group}: unknown key {name!r}; expected one of {', '.join(sorted(known))}"
                )
        out.setdefault(group, {}).update(items)
    return out


def _apply(p: QuadParams, groups: Mapping[str, Mapping[str, Any]]) -> QuadParams:
    kw = {}
    for group, items in groups.items():
        cls = _GROUPS[group]
        current = getattr(p, group)
        coerced = {}
        for f in fields(cls):
            if f.name in items:
                coerced[f.name] = _coerce(f"{group}.{f.name}", items[f.name], getattr(current, f.name), f)
        kw[group] = dataclasses.replace(current, **coerced)
    return dataclasses.replace(p, **kw)


def _coerce(name: str, value: Any, like: Any, f: dataclasses.Field) -> Any:
    unit = f.metadata.get("unit", "")
    if isinstance(like, tuple):
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != len(like):
            raise ValueError(f"{name}: expected {len(like)} numbers in {unit}, got {value!r}")
        return tuple(_number(f"{name}[{i}]", v, unit) for i, v in enumerate(value))
    return _number(name, value, unit)


def _number(name: str, value: Any, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            if isinstance(value, bool):
                raise TypeError
            value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected a number in {unit}, got {value!r}") from None
    return float(value)


def _validate(p: QuadParams) -> None:
    for group in _GROUPS:
        obj = getattr(p, group)
        for f in fields(obj):
            check, unit = f.metadata["check"], f.metadata["unit"]
            value = getattr(obj, f.name)
            values = value if isinstance(value, tuple) else (value,)
            for i, v in enumerate(values):
                label = f"{group}.{f.name}" + (f"[{i}]" if isinstance(value, tuple) else "")
                if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                    raise ValueError(f"{label}: expected a finite number in {unit}, got {v!r}")
                if check == _POSITIVE and not v > 0:
                    raise ValueError(f"{label}: expected a positive value in {unit}, got {v!r}")
                if check == _NONNEG and not v >= 0:
                    raise ValueError(f"{label}: expected a non-negative value in {unit}, got {v!r}")
                bound = f.metadata.get("bound")
                if bound is not None and abs(v) > bound:
                    raise ValueError(f"{label}: expected a value within ±{bound:g} {unit} (physically absurd beyond), "
                                     f"got {v!r}")
    v, r = p.vehicle, p.rotor
    if not r.u_max > r.u_min:
        raise ValueError(f"rotor.u_max: expected a value above rotor.u_min = {r.u_min} V, got {r.u_max!r}")
    Ix, Iy, Iz = v.Ix, v.Iy, v.Iz
    if Ix + Iy < Iz or Iy + Iz < Ix or Iz + Ix < Iy:
        raise ValueError(
            f"vehicle.I: expected principal inertias obeying the triangle inequality, got "
            f"Ix={Ix}, Iy={Iy}, Iz={Iz}"
        )
    if 2.0 * r.I_perp < r.Ir:
        raise ValueError(
            f"rotor.I_perp: expected at least I_r/2 = {r.Ir / 2} kg m^2 (triangle inequality), got {r.I_perp!r}"
        )
    if not 4.0 * r.mass < v.m:
        raise ValueError(f"rotor.mass: expected less than vehicle.m/4 = {v.m / 4} kg, got {r.mass!r}")
