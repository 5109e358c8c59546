"""The controller seam: what a controller is given, what it returns, and how it is found by name.

A controller is a class built as ``cls(params, Ts, settings)``:

* ``params``: the vehicle's nominal :class:`~qsim.params.QuadParams` (the controller's model; the scenario's
  ``controller_params``), ``Ts``: the control period [s], ``settings``: an instance of the class's
  ``Settings`` dataclass built from the scenario's ``controller_settings`` (validated by it; None when the
  class has no ``Settings``, and then ``controller_settings`` must be empty);
* per control sample, ``step(state, ref)`` with a :class:`State` (the estimate or the truth, whichever the
  loop flies on) and a :class:`~qsim.control.Reference` (ξ_d, ξ̇_d, ξ̈_d, Ψ_d, Ψ̇_d, Ψ̈_d from the reference
  filter) returns a :class:`ControlOutput` (four motor voltages [V], optionally Ω_d, lift, torques, attitude
  reference, saturation flag and named ``diagnostics``) or just the four voltages;
* optionally ``series``: ``{name: (width, unit, frame, description)}``, the diagnostics it returns; they become
  series of the result (and of the recording) of that name;
* optionally ``multirate = True``: ``step(state, ref, run_position, run_attitude)`` gets the scenario's
  position / attitude loop schedule (``position_dt``, ``attitude_dt``);
* optionally ``make_fused_step(filt, block, col)``: the loop's fast path (reference filter, controller and the
  row's columns in one call), as :class:`~qsim.control.Backstepping` declares.

Controllers are found by name: the built-in ``backstepping`` (the paper's, ``controller_settings.variant =
"full" | "simplified"``; the old ``controller = "full"`` / ``"simplified"`` keep working) and ``se3``
(:mod:`qsim.control.se3`), any class given to :func:`register_controller`, any installed package's entry point
in the ``qsim.controllers`` group, and ``"module:Class"`` for code outside the package (``--controller
examples.pd:PDController``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, NamedTuple, Protocol, Sequence, runtime_checkable

from qsim.plugins import Registry

__all__ = ["State", "ControlOutput", "Controller", "Capabilities", "RotorMixer", "register_controller", "controller_class",
           "controller_names", "build_settings", "BUILTIN", "ENTRY_POINT_GROUP", "DEFAULT_SERIES"]

ENTRY_POINT_GROUP = "qsim.controllers"
# built-in controllers: name -> "module:Class" (imported on first use)
BUILTIN = {"backstepping": "qsim.control.backstepping:Backstepping", "se3": "qsim.control.se3:SE3Controller"}

# the standard command columns a ControlOutput may fill (the others are NaN): name -> (width, unit, frame, doc)
DEFAULT_SERIES = {
    "u_volts": (4, "V", "", "motor voltages after saturation"),
    "omega_d": (4, "rad/s", "", "desired rotor speeds Ω_d"),
    "lift": (1, "N", "K_H", "total lift f"),
    "torques": (3, "N m", "K_H", "body torques T"),
    "rpy_d": (3, "rad", "K_E", "attitude reference (Φ_d, Θ_d, Ψ_d)"),
    "saturated": (1, "", "", "1 when a motor voltage was clipped"),
}


class State(NamedTuple):
    """What a controller is given each control sample (estimate or truth); sequences of floats.

    ``position_W``, ``velocity_W``, ``rpy``, ``rpy_rate`` and ``rotor_speeds`` are those of
    :class:`~qsim.control.ControlInput` (so the paper's controller takes either); ``omega_B`` is the body rate
    ω = R_r(η) η̇ of eq. (3) [rad/s] in K_H and ``t`` the control instant [s]."""

    position_W: Sequence[float]  # ζ in K_E [m]
    velocity_W: Sequence[float]  # ζ̇ in K_E [m/s]
    rpy: Sequence[float]  # η = (Φ, Θ, Ψ) [rad], Ψ continuous
    rpy_rate: Sequence[float]  # η̇ [rad/s]
    rotor_speeds: Sequence[float]  # Ω_i [rad/s] (tachometer, or Ω_d of the previous sample)
    omega_B: Sequence[float]  # ω in K_H [rad/s]
    t: float  # [s]

    @classmethod
    def from_input(cls, x, t: float) -> "State":
        """From a :class:`~qsim.control.ControlInput` (the loop's seam) at time ``t``."""
        phi, th = x.rpy[0], x.rpy[1]
        dphi, dth, dpsi = x.rpy_rate
        cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
        # eq. (3): ω_B = R_r η̇ with R_r = [[1, 0, −sΘ], [0, cΦ, sΦ cΘ], [0, −sΦ, cΦ cΘ]]
        om = (dphi - st * dpsi, cf * dth + sf * ct * dpsi, -sf * dth + cf * ct * dpsi)
        return cls(tuple(x.position_W), tuple(x.velocity_W), tuple(x.rpy), tuple(x.rpy_rate), tuple(x.rotor_speeds),
                   om, float(t))


class ControlOutput(NamedTuple):
    """One control sample's result. Only ``u_volts`` is required; the others fill the result's standard series
    (NaN when None); ``diagnostics`` maps the names the controller declares in ``series`` to values."""

    u_volts: Sequence[float]  # 4 motor voltages [V]
    omega_d: Sequence[float] | None = None  # desired rotor speeds [rad/s]
    lift: float | None = None  # f [N]
    torques: Sequence[float] | None = None  # T in K_H [N m]
    rpy_d: Sequence[float] | None = None  # attitude reference [rad]
    saturated: bool | None = None  # a voltage was clipped (None: the loop decides from u_min/u_max)
    diagnostics: Mapping[str, Any] | None = None


@runtime_checkable
class Controller(Protocol):
    """What the loop needs from a controller (see the module docstring for the optional parts)."""

    def __init__(self, params, Ts: float, settings) -> None: ...

    def step(self, state: State, ref) -> ControlOutput | Sequence[float]: ...


class Capabilities(NamedTuple):
    """The optional parts of the controller protocol a class declares (class attributes; defaults in brackets),
    read once when a run is built, so the loop never probes a controller as it flies:

    * ``multirate`` [False]: ``step(state, ref, run_position, run_attitude)`` gets the loop schedule;
    * ``make_fused_step`` [None]: ``make_fused_step(filt, block, col)``, the loop's one-call fast path;
    * ``series`` [{}]: the diagnostics it returns, ``{name: (width, unit, frame, description)}``;
    * ``full_command`` [False]: every sample fills Ω_d, lift, torques and the attitude reference (then the loop
      checks them finite, as it always checks the voltages);
    * ``omega_d_prev`` [not declared]: Ω_d of the previous sample (a property, None before the first), the rotor
      speeds an estimator seam without a tachometer hands on;
    * ``tilt_limited_count``, ``lift_clamped_count`` [not declared]: counters the summary reports.
    """

    multirate: bool
    fused: Any
    series: Mapping[str, tuple]
    full_command: bool
    omega_d_prev: bool
    counters: tuple[str, ...]

    @classmethod
    def of(cls, ctrl) -> "Capabilities":
        """What ``ctrl`` (an instance) declares; a one-line ValueError when a declaration has the wrong type."""
        kind = type(ctrl)
        multirate = getattr(kind, "multirate", False)
        if not isinstance(multirate, bool):
            raise ValueError(f"controller {kind.__name__}: multirate expected True or False, got {multirate!r}")
        full = getattr(kind, "full_command", False)
        if not isinstance(full, bool):
            raise ValueError(f"controller {kind.__name__}: full_command expected True or False, got {full!r}")
        fused = getattr(ctrl, "make_fused_step", None)
        if fused is not None and not callable(fused):
            raise ValueError(f"controller {kind.__name__}: make_fused_step expected a method, got {fused!r}")
        counters = tuple(c for c in ("tilt_limited_count", "lift_clamped_count") if hasattr(ctrl, c))
        return cls(multirate, fused, dict(getattr(ctrl, "series", None) or {}), full,
                   hasattr(kind, "omega_d_prev"), counters)


_PLUGINS = Registry("controller", ENTRY_POINT_GROUP, BUILTIN, lambda c: callable(getattr(c, "step", None)),
                    "a step(state, ref) method", aliases={"full": "backstepping", "simplified": "backstepping"})
_REGISTRY = _PLUGINS.registered


def register_controller(name: str, cls: type | None = None):
    """Register ``cls`` under ``name`` (``controller = "name"``); usable as ``@register_controller("name")``."""
    return _PLUGINS.register(name, cls)


def controller_names() -> list[str]:
    """Every name ``controller = ...`` accepts (besides ``module:Class``)."""
    return _PLUGINS.names()


def controller_class(name: str) -> type:
    """The class behind ``controller = name`` (built-in, registered, entry point or ``module:Class``);
    a one-line ValueError naming the field otherwise."""
    return _PLUGINS.get(name)


def build_settings(cls: type, settings: Mapping[str, Any]):
    """``cls.Settings(**settings)`` with one-line errors naming ``controller_settings.KEY``."""
    S = getattr(cls, "Settings", None)
    if S is None:
        if settings:
            raise ValueError(f"controller_settings: {cls.__name__} takes no settings, got {', '.join(settings)}")
        return None
    if dataclasses.is_dataclass(S):
        names = [f.name for f in dataclasses.fields(S)]
        for key in settings:
            if key not in names:
                raise ValueError(f"controller_settings: unknown key {key!r} for {cls.__name__}, expected one of "
                                 f"{', '.join(names)}")
    try:
        return S(**dict(settings))
    except (TypeError, ValueError) as e:
        msg = str(e)
        raise ValueError(msg if msg.startswith("controller_settings") else f"controller_settings: {msg}") from None


class RotorMixer:
    """Lift and body torques → motor voltages with the paper's allocation inverse (42) (E15) and rotor law (40)
    (E17), the same compiled functions the backstepping controller runs (``law.allocate``, ``law.rotor_law``,
    ``law.yaw_drag_demand``), so any controller can drive the motors as the paper's does.

    ``mix(f, T, rotor_speeds)`` returns (u_volts, Ω_d, saturated) and keeps Ω_d for the next sample's
    backward difference Ω̇_d."""

    def __init__(self, params, Ts: float, yaw_allocation: str = "paper", gains=None) -> None:
        from qsim.control.backstepping import Backstepping, ControllerConfig, ControllerGains

        cfg = ControllerConfig(Ts=Ts, yaw_allocation=yaw_allocation, gains=gains or ControllerGains())
        self._bs = Backstepping(params, cfg)
        from qsim.control import law

        self._law = law
        self._iTs = 1.0 / float(Ts)
        self.omega_d_prev = None
        self.saturated_samples = 0

    def mix(self, f: float, T, rotor_speeds):
        law, w, prev = self._law, self._bs._w, self.omega_d_prev
        has = prev is not None
        p = prev if has else (0.0, 0.0, 0.0, 0.0)
        iTs = self._iTs
        D = law.yaw_drag_demand(w, float(T[2]), float(f), has, *p, iTs)
        w1, w2, w3, w4 = law.allocate(w, float(T[0]), float(T[1]), float(D), float(f))
        u, od, sat = law.rotor_law(w, *(float(o) for o in rotor_speeds), w1, w2, w3, w4, has, *p, iTs)
        self.omega_d_prev = tuple(od)
        s = bool(sat[0] or sat[1] or sat[2] or sat[3])
        self.saturated_samples += s
        return tuple(u), tuple(od), s
