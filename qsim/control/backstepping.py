"""Backstepping controller of Section 4.2 (eq. (15)-(43)), corrected per docs/equations.md §2.5.

Cascade, one call per sample T_s (docs/equations.md §2.5.7 step 6):

    position law (28) → lift f and roll/pitch references (33)-(35) → attitude law (38)
    → allocation (42), corrected → rotor law (40), solved explicitly → motor voltages u_m [V]

Frames and units (docs/equations.md §2.1): K_E world, z up; ζ, ζ̇ in K_E [m, m/s]; η = (Φ, Θ, Ψ) Z-Y-X
angles [rad]; η̇ Euler-angle rates [rad/s]; T = (T₁, T₂, T₃) in K_H [N m]; f [N]; Ω [rad/s]; u [V].

Variants:
    ``full``: f_ξ = −G − (1/m) R_t K_t R_tᵀ ξ̇ (16), the full f_η of (17), g_η = (I R_r)⁻¹, ξ̈_d and
        Ψ̈_d from the reference.
    ``integral``: ``full`` with integral backstepping (Bouabdallah & Siegwart, IROS 2007) on x, y, z and Ψ:
        χ = ∫ q₁ dt, proportional gain I₃ + A₂A₁ + Λ, plus A₂ Λ χ (docs/integral_backstepping.md,
        the derivation); a steady force or torque leaves no offset. Anti-windup: χ held while the tilt or lift
        is limited or a motor voltage clipped, and |A₂ Λ χ| ≤ ``integral_limit``.
    ``simplified`` (39): f_ξ = −G, f_η = −I⁻¹[η̇ × (I η̇ + h)], g_η = I⁻¹, and by default also the
        paper's "further simplification" ξ̈_d = η̈_d = 0 (``ControllerConfig.acc_feedforward``).
Both: η̇_d = η̈_d = 0 for roll and pitch (docs/equations.md §0.5); the yaw error Ψ_d − Ψ is **not
wrapped**, so Ψ and Ψ_d must both be continuous (unwrapped) angles in the same branch — the path
tracker and the plants provide that, and a wrapped error would turn the long way after a 2π jump
of only one of them.

Gyroscopic term: h = s_g I_r Σ s_i Ω_i e₃ with the measured rotor speeds, s_g = +1 for ``physical``
(h = −I_r Ω_r e₃, docs/equations.md §0.2, E6) and −1 for ``paper`` (the printed (9)); the same meaning as
the analytic plant's ``gyro`` option.

The controller's :class:`~qsim.params.QuadParams` is its own nominal model; it may differ from the
plant's. The equations are the compiled functions of :mod:`qsim.control.law` (one per equation); the methods
``position_law``, ``attitude_law``, ``allocate`` and ``rotor_law`` call them, and :meth:`Backstepping.step` is
one call of ``law.step``, which chains the same functions. A subclass (or a class-level monkeypatch) that
overrides one of the four methods makes :meth:`~Backstepping.step` chain the methods in Python instead, so the
override flies in ``qsim run``; an edit of ``law.py`` changes both.
"""

from __future__ import annotations

import dataclasses

import math
from dataclasses import dataclass, field, fields
from typing import NamedTuple, Sequence

import numpy as np

from qsim.control import layout as L
from qsim.control.layout import step_signature  # noqa: F401  (with law.step's layout)
from qsim.guidance.reference import Reference  # the leaf module; re-exported here for compatibility
from qsim.params import QuadParams

__all__ = [
    "ControllerGains",
    "ControllerConfig",
    "ControlInput",
    "Reference",
    "Command",
    "PositionOutput",
    "Backstepping",
    "GYRO_SIGNS",
]

# Same meaning as qsim.plant.analytic.GYRO_SIGNS (a unit test keeps them equal): h = sign · I_r Σ s_i Ω_i e₃.
GYRO_SIGNS = {"physical": 1.0, "paper": -1.0}
VARIANTS = ("full", "simplified", "integral")
YAW_ALLOCATIONS = ("paper", "reaction")
_new_tuple = tuple.__new__
_LAWS = ("position_law", "attitude_law", "allocate", "rotor_law")


def _gain(default: tuple[float, ...], doc: str):
    return field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class ControllerGains:
    """Diagonals of the gain matrices of Table 3 (E31: the table is the controller gains). All > 0.

    Position: per axis s² + (a₁+a₂)s + (1+a₁a₂), eq. (32). Attitude: the same form, eq. (38).
    Rotor: error rate κ = (1+a_m1 a_m2)/(1+a_m1+a_m2) [1/s], eq. (43) with E17.
    Integral variant: per channel s³ + (a₁+a₂)s² + (1+a₁a₂+λ)s + a₂λ (docs/integral_backstepping.md), Hurwitz for every λ > 0.
    """

    A_xi1: tuple[float, float, float] = _gain((2.0, 1.6, 1.6), "A_ξ1, position, (x, y, z) [1/s]")
    A_xi2: tuple[float, float, float] = _gain((1.2, 1.2, 1.2), "A_ξ2, position, (x, y, z) [1/s]")
    A_eta1: tuple[float, float, float] = _gain((12.0, 12.0, 12.0), "A_η1, attitude, (Φ, Θ, Ψ) [1/s]")
    A_eta2: tuple[float, float, float] = _gain((8.0, 8.0, 8.0), "A_η2, attitude, (Φ, Θ, Ψ) [1/s]")
    A_m1: tuple[float, float, float, float] = _gain((0.04,) * 4, "A_m1, rotors 1-4 [-]")
    A_m2: tuple[float, float, float, float] = _gain((0.016,) * 4, "A_m2, rotors 1-4 [-]")
    Lambda: tuple[float, float, float, float] = _gain(
        (3.0, 3.0, 3.0, 10.0), "Λ of the integral variant, (x, y, z, Ψ) [1/s²] (not used by full, simplified)")

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            n = len(f.default)
            try:
                vals = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(f"ControllerGains.{f.name}: expected {n} positive numbers, got {value!r}") from None
            if len(vals) != n or not all(math.isfinite(v) and v > 0 for v in vals):
                raise ValueError(f"ControllerGains.{f.name}: expected {n} positive numbers, got {value!r}")
            object.__setattr__(self, f.name, vals)


@dataclass(frozen=True)
class ControllerConfig:
    """Controller options.

    Attributes:
        variant: ``"full"`` (eq. (16)-(17), (28), (38)), ``"simplified"`` (eq. (39)) or ``"integral"``
            (``full`` with integral backstepping on x, y, z, Ψ; the module docstring).
        Ts: sample time [s]; used for the backward difference Ω̇_d (docs/equations.md §2.5.6).
        tilt_limit_rad: bound on |Φ_d| and |Θ_d| [rad], in (0, π/2); default 35° (§0.5).
        gyro: ``"physical"`` (default, §0.2) or ``"paper"``; sign of h, see the module docstring.
        gains: :class:`ControllerGains` (Table 3).
        min_lift_fraction: f is clamped to at least this fraction of the nominal m g (> 0, < 1),
            because (33)-(35) need f > 0.
        acc_feedforward: use the reference accelerations ξ̈_d and Ψ̈_d. None (default) means True for
            ``full`` and False for ``simplified`` (the "further simplification" after (39)). The
            simplified variant with True is docs/equations.md §4 case B (max tracking error (5.4, 3.2, 5.1) mm).
        precision: ``"float64"`` or ``"float32"``: inputs, constants and every operation of the law in
            float32 (Section 8 of the paper), the float32 specialisation of the same compiled functions.
        yaw_allocation: ``"paper"`` (default): the yaw row of the allocation (42) asks the rotors' drag for
            all of T₃. ``"reaction"``: the yaw balance counts the motors' reaction torque −I_r Σ s_i Ω̇_d,i
            that the rotor law's Ω̇_d feed-forward produces, so the drag is asked for a low-passed T₃ and the
            rotors' acceleration supplies the rest at once (``law.yaw_drag_demand``). It flies the
            ``coherent`` set, on which the paper's law diverges at 50 Hz on MuJoCo (docs/parameters.md).
        integral_limit: the integral variant's anti-windup bound on |a₂ λ χ| per channel: (x, y, z) [m/s²]
            and Ψ [rad/s²]; default (4, 4, 4, 10).
    """

    variant: str = "full"
    Ts: float = 0.01
    tilt_limit_rad: float = math.radians(35.0)
    gyro: str = "physical"
    gains: ControllerGains = field(default_factory=ControllerGains)
    min_lift_fraction: float = 0.05
    acc_feedforward: bool | None = None
    precision: str = "float64"
    yaw_allocation: str = "paper"
    integral_limit: tuple = (4.0, 4.0, 4.0, 10.0)

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"ControllerConfig.variant: expected one of {', '.join(VARIANTS)}, got {self.variant!r}")
        if self.yaw_allocation not in YAW_ALLOCATIONS:
            raise ValueError(f"ControllerConfig.yaw_allocation: expected one of {', '.join(YAW_ALLOCATIONS)}, "
                             f"got {self.yaw_allocation!r}")
        if self.gyro not in GYRO_SIGNS:
            raise ValueError(f"ControllerConfig.gyro: expected one of {', '.join(GYRO_SIGNS)}, got {self.gyro!r}")
        for name, lo, hi, unit in (
            ("Ts", 0.0, math.inf, "s"),
            ("tilt_limit_rad", 0.0, math.pi / 2, "rad"),
            ("min_lift_fraction", 0.0, 1.0, "-"),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo < v < hi:
                raise ValueError(f"ControllerConfig.{name}: expected a number in ({lo}, {hi}) [{unit}], got {v!r}")
        if not (self.acc_feedforward is None or isinstance(self.acc_feedforward, bool)):
            raise ValueError(
                f"ControllerConfig.acc_feedforward: expected None, True or False, got {self.acc_feedforward!r}"
            )
        if self.precision not in ("float64", "float32"):
            raise ValueError(f"ControllerConfig.precision: expected 'float64' or 'float32', got {self.precision!r}")
        try:
            lim = tuple(float(a) for a in self.integral_limit)
        except (TypeError, ValueError):
            lim = ()
        if len(lim) != 4 or not all(math.isfinite(a) and a > 0 for a in lim):
            raise ValueError(f"ControllerConfig.integral_limit: expected 4 positive numbers (x, y, z [m/s²], "
                             f"Ψ [rad/s²]), got {self.integral_limit!r}")
        object.__setattr__(self, "integral_limit", lim)
        if not isinstance(self.gains, ControllerGains):
            raise ValueError(f"ControllerConfig.gains: expected a ControllerGains, got {self.gains!r}")


class ControlInput(NamedTuple):
    """What the controller sees (truth or estimate); sequences of Python floats."""

    position_W: Sequence[float]  # ζ in K_E [m], (3,)
    velocity_W: Sequence[float]  # ζ̇ in K_E [m/s], (3,)
    rpy: Sequence[float]  # η = (Φ, Θ, Ψ) [rad], Ψ continuous, (3,)
    rpy_rate: Sequence[float]  # η̇ [rad/s], (3,)
    rotor_speeds: Sequence[float]  # Ω_i ≥ 0 [rad/s], (4,)

    @classmethod
    def from_plant_state(cls, s) -> "ControlInput":
        """From a :class:`qsim.plant.PlantState` (numpy arrays → lists of floats)."""
        v = s.__dict__.get("_vector")
        if v is not None:  # the plants' state vector (PlantState.from_vector): one conversion
            x = v.tolist()
            return cls(x[0:3], x[3:6], x[6:9], x[16:19], x[12:16])
        return cls(s.position_W.tolist(), s.velocity_W.tolist(), s.rpy.tolist(), s.rpy_rate.tolist(),
                   s.rotor_speeds.tolist())


class PositionOutput(NamedTuple):
    """Output of the position loop (28), (33)-(35), held by the attitude loop when it runs faster."""

    f: float  # lift [N] (after clamping)
    phi_d: float  # Φ_d [rad]
    theta_d: float  # Θ_d [rad]
    psi_d: float  # Ψ_d [rad] (the reference's, continuous)
    yaw_rate: float  # Ψ̇_d [rad/s]
    yaw_acc: float  # Ψ̈_d [rad/s²]
    tilt_limited: bool
    lift_clamped: bool


class Command(NamedTuple):
    """Output of one controller sample."""

    u_volts: tuple[float, float, float, float]  # motor voltages after saturation [V]
    omega_d: tuple[float, float, float, float]  # desired rotor speeds Ω_d [rad/s]
    f: float  # lift [N] (after clamping)
    T: tuple[float, float, float]  # body torques (T₁, T₂, T₃) in K_H [N m]
    rpy_d: tuple[float, float, float]  # (Φ_d, Θ_d, Ψ_d) [rad]
    tilt_limited: bool  # an asin argument in (35) was clipped to ±sin(tilt_limit)
    lift_clamped: bool  # f from (33) was below the minimum (or undefined) and was clamped
    saturated: tuple[bool, bool, bool, bool]  # voltage of motor i was clipped to [u_min, u_max]


class Backstepping:
    """The backstepping controller with its nominal model ``params``.

    :meth:`compute` is side-effect free; :meth:`step` wraps it, keeps Ω_d of the previous sample for
    the backward difference Ω̇_d and counts the flags. The laws are :mod:`qsim.control.law`'s functions
    (see the module docstring for overriding them).
    """

    full_command = True  # every sample gives Ω_d, lift, torques and η_d (the loop checks them finite)

    def __init__(self, params: QuadParams, config: ControllerConfig = ControllerConfig(),
                 settings: ControllerConfig | None = None) -> None:
        """``Backstepping(params, config)``, or as every controller of :mod:`qsim.control.api` is built,
        ``Backstepping(params, Ts, settings)``: ``settings`` (a :class:`ControllerConfig`, the scenario's
        ``controller_settings`` validated) with its ``Ts`` set to the control period ``Ts``."""
        if isinstance(config, (int, float)) and not isinstance(config, bool):
            Ts, config = float(config), settings if settings is not None else ControllerConfig()
            if isinstance(config, ControllerConfig) and config.Ts != Ts:
                config = dataclasses.replace(config, Ts=Ts)
        if not isinstance(params, QuadParams):
            raise ValueError(f"Backstepping: params expected a QuadParams, got {type(params).__name__}")
        if not isinstance(config, ControllerConfig):
            raise ValueError(f"Backstepping: config expected a ControllerConfig, got {type(config).__name__}")
        if not params.rotor.d > 0:
            raise ValueError(f"Backstepping: params.rotor.d expected > 0 (yaw allocation (42) divides by d), "
                             f"got {params.rotor.d!r}")
        self.params = params
        self.config = config
        v, r, gn = params.vehicle, params.rotor, config.gains
        self.kappa = tuple((1.0 + a1 * a2) / (1.0 + a1 + a2) for a1, a2 in zip(gn.A_m1, gn.A_m2))  # E17
        integral = config.variant == "integral"
        lam = gn.Lambda if integral else (0.0,) * 4
        kp = [1.0 + a1 * a2 + q for a1, a2, q in zip(gn.A_xi1, gn.A_xi2, lam)]  # I₃ + A_ξ2 A_ξ1 (+ Λ), eq. (28)
        kd = [a1 + a2 for a1, a2 in zip(gn.A_xi1, gn.A_xi2)]  # A_ξ1 + A_ξ2
        ka = [1.0 + a1 * a2 for a1, a2 in zip(gn.A_eta1, gn.A_eta2)]  # eq. (38)
        ka[2] += lam[3]  # integral variant: λ_Ψ
        kb = [a1 + a2 for a1, a2 in zip(gn.A_eta1, gn.A_eta2)]
        full = config.variant in ("full", "integral")
        ff = full if config.acc_feedforward is None else config.acc_feedforward
        self._f32 = config.precision == "float32"
        self._num = np.float32 if self._f32 else float
        # constants (layout law.C_*) and the step's state, in the controller's precision; counters in float64
        self._w = w = np.zeros(L.SIZE, dtype=np.float32 if self._f32 else np.float64)
        w[L.C_M], w[L.C_G] = v.m, v.g
        w[L.C_KT:L.C_KT + 3], w[L.C_KP:L.C_KP + 3], w[L.C_KD:L.C_KD + 3] = v.Kt, kp, kd
        w[L.C_SMAX], w[L.C_FMIN] = math.sin(config.tilt_limit_rad), config.min_lift_fraction * v.m * v.g
        w[L.C_I:L.C_I + 3], w[L.C_KR:L.C_KR + 3] = (v.Ix, v.Iy, v.Iz), v.Kr
        w[L.C_HIR] = GYRO_SIGNS[config.gyro] * r.Ir
        w[L.C_KA:L.C_KA + 3], w[L.C_KB:L.C_KB + 3] = ka, kb
        w[L.C_K0], w[L.C_K1], w[L.C_K2], w[L.C_IKU] = r.k_omega0, r.k_omega1, r.k_omega2, 1.0 / r.k_u
        w[L.C_KAP:L.C_KAP + 4], w[L.C_ITS] = self.kappa, 1.0 / config.Ts
        w[L.C_UMIN], w[L.C_UMAX] = r.u_min, r.u_max
        w[L.C_I2LB], w[L.C_I4D], w[L.C_I4B] = 1.0 / (2.0 * v.l * r.b), 1.0 / (4.0 * r.d), 1.0 / (4.0 * r.b)
        w[L.C_FULL], w[L.C_FF] = float(full), float(ff)
        w[L.C_REACT] = float(config.yaw_allocation == "reaction")
        w[L.C_IRH], w[L.C_D] = r.Ir / (2.0 * r.d), r.d
        if integral:
            a2 = (*gn.A_xi2, gn.A_eta2[2])
            ki = [a * q for a, q in zip(a2, lam)]
            w[L.C_INT], w[L.C_KI:L.C_KI + 4] = 1.0, ki
            w[L.C_XMAX:L.C_XMAX + 4] = [lim / k for lim, k in zip(config.integral_limit, ki)]
        self._n = np.zeros(L.N_COUNT)
        law = _law()
        from qsim import _jit

        stock = (all(getattr(type(self), name) is _METHODS[name] for name in _LAWS)
                 and all(getattr(law, name) is f for name, f in law.STOCK.items()))
        # compiled or loaded from the cache here, not in the first step
        self._kern = _jit.entry(law.step, step_signature(w.dtype)) if stock else None
        self.reset()

    def reset(self) -> None:
        """Forget Ω_d of the previous sample and the held loop outputs, and zero the counters."""
        self._w[L.N_CONST:] = 0.0
        self._n[:] = 0.0
        self._odp: tuple[float, float, float, float] | None = None
        self._pos: PositionOutput | None = None  # held position-loop outputs (multi-rate), composed path
        self._T: tuple | None = None  # held attitude-loop torques, composed path

    @property
    def impl(self) -> str:
        """``"fast"`` when :meth:`step` is one call of ``law.step``, ``"python"`` when it chains overridden
        methods."""
        return "python" if self._kern is None else "fast"

    @property
    def omega_d_prev(self) -> tuple[float, float, float, float] | None:
        """Ω_d (4,) of the previous sample [rad/s], None before the first."""
        return self._odp

    @omega_d_prev.setter
    def omega_d_prev(self, value) -> None:
        self._odp = None if value is None else tuple(value)
        w, i = self._w, L.S_PREV
        if value is None:
            w[i:i + 5] = 0.0
        else:
            w[i:i + 4] = self._odp
            w[i + 4] = 1.0

    @property
    def integral(self) -> tuple[float, float, float, float]:
        """The integral variant's χ: ∫(ξ_d − ξ) dt (x, y, z) [m s] and ∫(Ψ_d − Ψ) dt [rad s] (zeros otherwise)."""
        return tuple(float(a) for a in self._w[L.S_INT:L.S_INT + 4])

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of :meth:`get_state`'s entries."""
        chi = ("chi_x", "chi_y", "chi_z", "chi_yaw") if self.config.variant == "integral" else ()
        return ("Omega_d1", "Omega_d2", "Omega_d3", "Omega_d4", *chi)

    def get_state(self):
        """The state kept between samples, for linearisation (:mod:`qsim.analysis`): Ω_d of the previous sample
        [rad/s] (NaN before the first) and, with the integral variant, χ (4)."""
        w = self._w
        od = list(w[L.S_PREV:L.S_PREV + 4]) if w[L.S_PREV + 4] else [math.nan] * 4
        chi = list(self.integral) if self.config.variant == "integral" else []
        return np.array([*od, *chi], dtype=float)

    def set_state(self, v) -> None:
        """Set :meth:`get_state`'s entries."""
        v = [float(a) for a in v]
        self.omega_d_prev = v[0:4]
        if self.config.variant == "integral":
            w = self._w
            w[L.S_INT:L.S_INT + 4] = v[4:8]
            # as between two samples of a single-rate run: one rotor-loop sample since each law's last run, no
            # saturation since (the integral then advances by T_s at the next sample, as it does in a run)
            w[L.S_INT_N:L.S_INT_N + 2] = 1.0
            w[L.S_INT_SAT:L.S_INT_SAT + 2] = 0.0
            w[L.S_POS + 6], w[L.S_POS + 7], w[L.S_POS + 8] = 0.0, 0.0, 1.0  # a previous position run, unlimited
            w[L.S_T + 3] = 1.0  # a previous attitude run

    @property
    def steps(self) -> int:
        """Number of :meth:`step` calls since the last reset."""
        return int(self._n[L.N_STEPS])

    @property
    def tilt_limited_count(self) -> int:
        """Position-loop runs whose Φ_d or Θ_d was clipped to the tilt limit."""
        return int(self._n[L.N_TILT])

    @property
    def lift_clamped_count(self) -> int:
        """Position-loop runs whose lift was clamped to the minimum."""
        return int(self._n[L.N_LIFT])

    @property
    def saturated_samples(self) -> int:
        """Samples with at least one motor voltage clipped."""
        return int(self._n[L.N_SAT])

    @property
    def saturated_count(self) -> list[int]:
        """Per motor: samples whose voltage was clipped."""
        return [int(v) for v in self._n[L.N_SAT_MOTOR:L.N_SAT_MOTOR + 4]]

    def allocate(self, T, f: float) -> tuple[float, float, float, float]:
        """Ω²_d (4,) [rad²/s²] for torques T (3,) [N m] and lift f [N]: ``law.allocate``, eq. (42) (E15)."""
        law = _law()
        v = self._num
        # numba boxes a float32 result as a Python float: the shells give back the controller's precision
        return tuple(v(a) for a in law.allocate(self._w, v(T[0]), v(T[1]), v(T[2]), v(f)))

    def compute(self, x: ControlInput, ref: Reference, omega_d_prev=None) -> Command:
        """One sample of the control law (all three loops). ``omega_d_prev``: Ω_d (4,) of the previous
        sample, or None at the first sample (then Ω̇_d = 0)."""
        pos = self.position_law(x, ref)
        T = self.attitude_law(x, ref, pos)
        return self.rotor_law(x, pos, T, omega_d_prev)

    def position_law(self, x: ControlInput, ref: Reference) -> PositionOutput:
        """Position loop: ``law.position_law``, eq. (28) and the lift and roll/pitch references (33)-(35)."""
        law = _law()
        v = self._num
        f, phid, thd, tilt, lift = law.position_law(
            self._w, *(v(a) for a in x.position_W), *(v(a) for a in x.velocity_W), *(v(a) for a in x.rpy),
            *(v(a) for a in ref.pos), *(v(a) for a in ref.vel), *(v(a) for a in ref.acc))
        return PositionOutput(v(f), v(phid), v(thd), v(ref.yaw), v(ref.yaw_rate), v(ref.yaw_acc), bool(tilt), bool(lift))

    def attitude_law(self, x: ControlInput, ref: Reference, pos: PositionOutput) -> tuple:
        """Attitude loop: ``law.attitude_law``, eq. (38) (``full``) or (39) (``simplified``): torques
        (T₁, T₂, T₃) [N m] for the references of ``pos`` (``ref`` is not used, kept for symmetry)."""
        law = _law()
        v = self._num
        return tuple(v(a) for a in law.attitude_law(
            self._w, *(v(a) for a in x.rpy), *(v(a) for a in x.rpy_rate), *(v(a) for a in x.rotor_speeds),
            v(pos.phi_d), v(pos.theta_d), v(pos.psi_d), v(pos.yaw_rate), v(pos.yaw_acc)))

    def rotor_law(self, x: ControlInput, pos: PositionOutput, T, omega_d_prev, Ts: float | None = None) -> Command:
        """``law.yaw_drag_demand`` (T₃, or T₃ less the rotors' reaction with ``yaw_allocation="reaction"``),
        :meth:`allocate` and ``law.rotor_law``, eq. (40) solved for u (E17). ``Ts``: the rotor loop's period
        for Ω̇_d (default ``config.Ts``)."""
        law = _law()
        v = self._num
        prev = (0.0,) * 4 if omega_d_prev is None else omega_d_prev
        iTs = self._w[L.C_ITS] if Ts is None else v(1.0 / Ts)
        D = v(law.yaw_drag_demand(self._w, v(T[2]), v(pos.f), omega_d_prev is not None, *(v(a) for a in prev), iTs))
        w1, w2, w3, w4 = self.allocate((T[0], T[1], D), pos.f)
        u, od, sat = law.rotor_law(self._w, *(v(a) for a in x.rotor_speeds), v(w1), v(w2), v(w3), v(w4),
                                   omega_d_prev is not None, *(v(a) for a in prev), iTs)
        return Command(tuple(v(a) for a in u), tuple(v(a) for a in od), pos.f, tuple(T),
                       (pos.phi_d, pos.theta_d, pos.psi_d), pos.tilt_limited, pos.lift_clamped, tuple(bool(s) for s in sat))

    multirate = True  # the loop passes the position / attitude schedule to step (qsim.control.api)

    def make_fused_step(self, filt, block, col: int):
        """The loop's fast path (:func:`qsim.control.fused.make_fused_step`): reference filter, this controller
        and the row's reference and command columns in one compiled call when no law is overridden."""
        from qsim.control.fused import make_fused_step

        return make_fused_step(filt, self, block, col)

    def step(self, x: ControlInput, ref: Reference, run_position: bool = True, run_attitude: bool = True) -> Command:
        """One rotor-loop sample with the stored Ω_d of the previous sample; updates it and the counters.

        Multi-rate (paper Section 8): ``run_position`` / ``run_attitude`` False hold the position loop's
        outputs (f, Φ_d, Θ_d) and the attitude loop's torques from their last run; the rotor loop (40) runs
        every call. With both True (default) this is :meth:`compute`."""
        kern = self._kern
        if kern is None:
            return self._step_composed(x, ref, run_position, run_attitude)
        r = kern(self._w, self._n, run_position, run_attitude, *x.position_W, *x.velocity_W, *x.rpy, *x.rpy_rate,
                 *x.rotor_speeds, *ref.pos, *ref.vel, *ref.acc, ref.yaw, ref.yaw_rate, ref.yaw_acc)
        self._odp = r[1]
        return _new_tuple(Command, r)

    def _step_composed(self, x: ControlInput, ref: Reference, run_position: bool, run_attitude: bool) -> Command:
        """:meth:`step` chaining the (overridden) methods, with the holds and counters of ``law.step``."""
        n, w, v = self._n, self._w, self._num
        law = _law()
        if run_position or self._pos is None:
            p0 = self._pos
            law.integrate_position(w, p0 is None or p0.tilt_limited or p0.lift_clamped,
                                   *(v(a) - v(b) for a, b in zip(ref.pos, x.position_W)))
            self._pos = pos = self.position_law(x, ref)
            n[L.N_TILT] += pos.tilt_limited
            n[L.N_LIFT] += pos.lift_clamped
        if run_attitude or self._T is None:
            law.integrate_yaw(w, self._T is None, v(self._pos.psi_d) - v(x.rpy[2]))
            self._T = self.attitude_law(x, ref, self._pos)
        cmd = self.rotor_law(x, self._pos, self._T, self._odp)
        self._odp = cmd.omega_d
        law.integral_tick(w, any(cmd.saturated))
        n[L.N_STEPS] += 1.0
        if any(cmd.saturated):
            n[L.N_SAT] += 1.0
            n[L.N_SAT_MOTOR:L.N_SAT_MOTOR + 4] += cmd.saturated
        return cmd


_METHODS = {name: getattr(Backstepping, name) for name in _LAWS}


def _law():
    """The compiled law module (imported on first use: configuration code does not load numba)."""
    from qsim.control import law

    return law  # to see an overriding subclass or monkeypatch
