"""Backstepping controller of Section 4.2 (eq. (15)-(43)), corrected per EQUATIONS.md §2.5.

Cascade, one call per sample T_s (EQUATIONS.md §2.5.7 step 6):

    position law (28) → lift f and roll/pitch references (33)-(35) → attitude law (38)
    → allocation (42), corrected → rotor law (40), solved explicitly → motor voltages u_m [V]

Frames and units (EQUATIONS.md §2.1): K_E world, z up; ζ, ζ̇ in K_E [m, m/s]; η = (Φ, Θ, Ψ) Z-Y-X
angles [rad]; η̇ Euler-angle rates [rad/s]; T = (T₁, T₂, T₃) in K_H [N m]; f [N]; Ω [rad/s]; u [V].

Variants:
    ``full``: f_ξ = −G − (1/m) R_t K_t R_tᵀ ξ̇ (16), the full f_η of (17), g_η = (I R_r)⁻¹, ξ̈_d and
        Ψ̈_d from the reference.
    ``simplified`` (39): f_ξ = −G, f_η = −I⁻¹[η̇ × (I η̇ + h)], g_η = I⁻¹, and by default also the
        paper's "further simplification" ξ̈_d = η̈_d = 0 (``ControllerConfig.acc_feedforward``).
Both: η̇_d = η̈_d = 0 for roll and pitch (EQUATIONS.md §0.5); the yaw error Ψ_d − Ψ is **not
wrapped**, so Ψ and Ψ_d must both be continuous (unwrapped) angles in the same branch — the path
tracker and the plants provide that, and a wrapped error would turn the long way after a 2π jump
of only one of them.

Gyroscopic term: h = s_g I_r Σ s_i Ω_i e₃ with the measured rotor speeds, s_g = +1 for ``physical``
(h = −I_r Ω_r e₃, EQUATIONS.md §0.2, E6) and −1 for ``paper`` (the printed (9)); the same meaning as
the analytic plant's ``gyro`` option.

The controller's :class:`~qsim.params.QuadParams` is its own nominal model; it may differ from the
plant's. :meth:`Backstepping.compute` and the law's methods are pure scalar ``math`` on Python floats
(numpy scalars work but are about 2x slower; use :meth:`ControlInput.from_plant_state`); they are the
reference. In float64 :meth:`Backstepping.step` runs the same law as one compiled call
(``qsim/control/_kernels.py``, bit-identical, ≈ 1.2 µs instead of ≈ 5 µs), and
:func:`qsim.control.fused.make_fused_step` runs the reference filter and the controller of a sample in one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import NamedTuple, Sequence

import numpy as np

from qsim.control import _kernels
from qsim.numerics import MATH32, MATH64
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
VARIANTS = ("full", "simplified")
YAW_ALLOCATIONS = ("paper", "reaction")
IMPLS = ("fast", "python")
_new_tuple = tuple.__new__
_S_CNT = _kernels.S_CNT


def _gain(default: tuple[float, ...], doc: str):
    return field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class ControllerGains:
    """Diagonals of the gain matrices of Table 3 (E31: the table is the controller gains). All > 0.

    Position: per axis s² + (a₁+a₂)s + (1+a₁a₂), eq. (32). Attitude: the same form, eq. (38).
    Rotor: error rate κ = (1+a_m1 a_m2)/(1+a_m1+a_m2) [1/s], eq. (43) with E17.
    """

    A_xi1: tuple[float, float, float] = _gain((2.0, 1.6, 1.6), "A_ξ1, position, (x, y, z) [1/s]")
    A_xi2: tuple[float, float, float] = _gain((1.2, 1.2, 1.2), "A_ξ2, position, (x, y, z) [1/s]")
    A_eta1: tuple[float, float, float] = _gain((12.0, 12.0, 12.0), "A_η1, attitude, (Φ, Θ, Ψ) [1/s]")
    A_eta2: tuple[float, float, float] = _gain((8.0, 8.0, 8.0), "A_η2, attitude, (Φ, Θ, Ψ) [1/s]")
    A_m1: tuple[float, float, float, float] = _gain((0.04,) * 4, "A_m1, rotors 1-4 [-]")
    A_m2: tuple[float, float, float, float] = _gain((0.016,) * 4, "A_m2, rotors 1-4 [-]")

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
        variant: ``"full"`` (eq. (16)-(17), (28), (38)) or ``"simplified"`` (eq. (39)).
        Ts: sample time [s]; used for the backward difference Ω̇_d (EQUATIONS.md §2.5.6).
        tilt_limit_rad: bound on |Φ_d| and |Θ_d| [rad], in (0, π/2); default 35° (§0.5).
        gyro: ``"physical"`` (default, §0.2) or ``"paper"``; sign of h, see the module docstring.
        gains: :class:`ControllerGains` (Table 3).
        min_lift_fraction: f is clamped to at least this fraction of the nominal m g (> 0, < 1),
            because (33)-(35) need f > 0.
        acc_feedforward: use the reference accelerations ξ̈_d and Ψ̈_d. None (default) means True for
            ``full`` and False for ``simplified`` (the "further simplification" after (39)). The
            simplified variant with True is EQUATIONS.md §4 case B (max tracking error (5.4, 3.2, 5.1) mm).
        yaw_allocation: ``"paper"`` (default): the yaw row of the allocation (42) asks the rotors' drag for
            all of T₃. ``"reaction"``: the yaw balance counts the motors' reaction torque −I_r Σ s_i Ω̇_d,i
            that the rotor law's Ω̇_d feed-forward produces, so the drag is asked for a low-passed T₃ and
            the rotors' acceleration supplies the rest at once (derivation in :meth:`Backstepping.rotor_law`
            and ``qsim/control/yaw_channel.py``). It flies the ``coherent`` set, on which the paper's law
            diverges at 50 Hz on MuJoCo (README "Parameters").
        precision: ``"float64"`` (Python floats; compiled :meth:`Backstepping.step`) or ``"float32"``:
            inputs, constants and every operation of the law in numpy float32 (Section 8 of the paper; on
            the Python path, about 5x slower than the Python float64 law).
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
        return cls(s.position_W.tolist(), s.velocity_W.tolist(), s.rpy.tolist(), s.rpy_rate.tolist(),
                   s.rotor_speeds.tolist())


class Reference(NamedTuple):
    """Desired ξ_d, ξ̇_d, ξ̈_d in K_E [m, m/s, m/s²] and Ψ_d, Ψ̇_d, Ψ̈_d [rad, rad/s, rad/s²]."""

    pos: Sequence[float]
    vel: Sequence[float]
    acc: Sequence[float]
    yaw: float
    yaw_rate: float
    yaw_acc: float

    @classmethod
    def from_filter(cls, outputs) -> "Reference":
        """From :meth:`qsim.guidance.ReferenceFilter.outputs` with channels (x, y, z, Ψ)."""
        y, yd, ydd = outputs
        return _new_tuple(cls, (y[:3], yd[:3], ydd[:3], y[3], yd[3], ydd[3]))

    @classmethod
    def hold(cls, pos, yaw: float) -> "Reference":
        """A constant set point (all derivatives zero)."""
        return cls(tuple(float(v) for v in pos), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), float(yaw), 0.0, 0.0)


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
    the backward difference Ω̇_d and counts the flags.

    ``impl``: ``"fast"`` (default): :meth:`step` in float64 is one call of the compiled kernel (compiled or
    loaded from numba's cache here, at construction); ``"python"``: the law's methods (always so in float32
    or without numba). Both give the same bits.
    """

    def __init__(self, params: QuadParams, config: ControllerConfig = ControllerConfig(), *,
                 impl: str = "fast") -> None:
        if impl not in IMPLS:
            raise ValueError(f"Backstepping: impl expected one of {', '.join(IMPLS)}, got {impl!r}")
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
        kp = [1.0 + a1 * a2 for a1, a2 in zip(gn.A_xi1, gn.A_xi2)]  # I₃ + A_ξ2 A_ξ1, eq. (28)
        kd = [a1 + a2 for a1, a2 in zip(gn.A_xi1, gn.A_xi2)]  # A_ξ1 + A_ξ2
        ka = [1.0 + a1 * a2 for a1, a2 in zip(gn.A_eta1, gn.A_eta2)]  # eq. (38)
        kb = [a1 + a2 for a1, a2 in zip(gn.A_eta1, gn.A_eta2)]
        self._full = config.variant == "full"
        self._ff = self._full if config.acc_feedforward is None else config.acc_feedforward
        cp = (v.m, v.g, *v.Kt, *kp, *kd, math.sin(config.tilt_limit_rad), config.min_lift_fraction * v.m * v.g)
        ca = (v.Ix, v.Iy, v.Iz, *v.Kr, GYRO_SIGNS[config.gyro] * r.Ir, *ka, *kb)
        cr = (r.k_omega0, r.k_omega1, r.k_omega2, 1.0 / r.k_u, *self.kappa, 1.0 / config.Ts, r.u_min, r.u_max)
        mix = (1.0 / (2.0 * v.l * r.b), 1.0 / (4.0 * r.d), 1.0 / (4.0 * r.b))
        cy = (r.Ir / (2.0 * r.d), r.d)  # the reaction-aware yaw allocation's constants
        self._react = config.yaw_allocation == "reaction"
        self._f32 = config.precision == "float32"
        if self._f32:  # every constant a numpy float32 scalar; NumPy ≥ 2 keeps float32 ⊕ Python float in float32
            cp, ca, cr, mix, cy = (tuple(np.float32(c) for c in group) for group in (cp, ca, cr, mix, cy))
            self._math, self._zero = MATH32, np.float32(0.0)
        else:
            self._math, self._zero = MATH64, 0.0
        self._cp, self._ca, self._cr, self._mix, self._cy = cp, ca, cr, mix, cy
        # constants and state of the compiled step (qsim/control/_kernels.py); the counters live here for both paths
        self._w = np.zeros(_kernels.SIZE)
        self._w[: _kernels.N_CONST] = (*cp, *ca, *cr, *mix, float(self._full), float(self._ff), float(self._react),
                                       *cy)
        self._kern = None
        if impl == "fast" and not self._f32 and _kernels.AVAILABLE:
            self._kern = _kernels.compiled("step")  # compiled or loaded from the cache here, not in the first step
        self.reset()

    def reset(self) -> None:
        """Forget Ω_d of the previous sample and the held loop outputs, and zero the counters."""
        self._w[_kernels.N_CONST:] = 0.0
        self._odp: tuple[float, float, float, float] | None = None
        self._pos: PositionOutput | None = None  # held position-loop outputs (multi-rate)
        self._T: tuple | None = None  # held attitude-loop torques

    @property
    def impl(self) -> str:
        """``"fast"`` when :meth:`step` runs the compiled kernel, else ``"python"`` (float32, or no numba)."""
        return "python" if self._kern is None else "fast"

    @property
    def omega_d_prev(self) -> tuple[float, float, float, float] | None:
        """Ω_d (4,) of the previous sample [rad/s], None before the first."""
        return self._odp

    @omega_d_prev.setter
    def omega_d_prev(self, value) -> None:
        self._odp = None if value is None else tuple(value)
        w, i = self._w, _kernels.S_PREV
        if value is None:
            w[i:i + 5] = 0.0
        else:
            w[i:i + 4] = self._odp
            w[i + 4] = 1.0

    @property
    def steps(self) -> int:
        """Number of :meth:`step` calls since the last reset."""
        return int(self._w[_S_CNT])

    @property
    def tilt_limited_count(self) -> int:
        """Position-loop runs whose Φ_d or Θ_d was clipped to the tilt limit."""
        return int(self._w[_S_CNT + 1])

    @property
    def lift_clamped_count(self) -> int:
        """Position-loop runs whose lift was clamped to the minimum."""
        return int(self._w[_S_CNT + 2])

    @property
    def saturated_samples(self) -> int:
        """Samples with at least one motor voltage clipped."""
        return int(self._w[_S_CNT + 3])

    @property
    def saturated_count(self) -> list[int]:
        """Per motor: samples whose voltage was clipped."""
        return [int(v) for v in self._w[_S_CNT + 4:_S_CNT + 8]]

    def allocate(self, T, f: float) -> tuple[float, float, float, float]:
        """Ω²_d (4,) [rad²/s²] for torques T (3,) [N m] and lift f [N]: corrected eq. (42), the exact
        inverse of (8) (E15: last column (4b)⁻¹, not (4d)⁻¹). Not clipped."""
        i2lb, i4d, i4b = self._mix
        T1, T2, T3 = T
        fb = f * i4b
        return (
            fb - T2 * i2lb - T3 * i4d,
            fb - T1 * i2lb + T3 * i4d,
            fb + T2 * i2lb - T3 * i4d,
            fb + T1 * i2lb + T3 * i4d,
        )

    def compute(self, x: ControlInput, ref: Reference, omega_d_prev=None) -> Command:
        """One sample of the control law (all three loops). ``omega_d_prev``: Ω_d (4,) of the previous
        sample, or None at the first sample (then Ω̇_d = 0)."""
        if self._f32:
            x, ref = self._cast(x, ref)
        pos = self.position_law(x, ref)
        T = self.attitude_law(x, ref, pos)
        return self.rotor_law(x, pos, T, omega_d_prev)

    @staticmethod
    def _cast(x: ControlInput, ref: Reference) -> tuple[ControlInput, Reference]:
        """Inputs as numpy float32 (precision float32): measurements and references enter the law
        rounded to single precision, as on the embedded target."""
        f32 = np.float32
        x = ControlInput(*(tuple(f32(v) for v in part) for part in x))
        ref = Reference(tuple(f32(v) for v in ref.pos), tuple(f32(v) for v in ref.vel), tuple(f32(v) for v in ref.acc),
                        f32(ref.yaw), f32(ref.yaw_rate), f32(ref.yaw_acc))
        return x, ref

    def position_law(self, x: ControlInput, ref: Reference) -> PositionOutput:
        """Position loop: eq. (28) and the lift and roll/pitch references (33)-(35)."""
        m, g, ktx, kty, ktz, kpx, kpy, kpz, kdx, kdy, kdz, s_max, f_min = self._cp
        M = self._math
        px, py, pz = x.position_W
        vx, vy, vz = x.velocity_W
        phi, th, psi = x.rpy
        xd, yd, zd = ref.pos
        vxd, vyd, vzd = ref.vel
        cf, sf = M.cos(phi), M.sin(phi)
        ct, st = M.cos(th), M.sin(th)
        cp, sp = M.cos(psi), M.sin(psi)

        # Position law, eq. (28): ν = ξ̈_d − f_ξ + (I₃ + A_ξ2A_ξ1) q_ξ1 + (A_ξ1 + A_ξ2) q̇_ξ1 (E10-E12)
        nux = kpx * (xd - px) + kdx * (vxd - vx)
        nuy = kpy * (yd - py) + kdy * (vyd - vy)
        nuz = kpz * (zd - pz) + kdz * (vzd - vz) + g
        if self._ff:
            axd, ayd, azd = ref.acc
            nux += axd
            nuy += ayd
            nuz += azd
        if self._full:
            # −f_ξ − G = (1/m) R_t K_t R_tᵀ ξ̇, eq. (16)
            r00, r01, r02 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
            r10, r11, r12 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
            r20, r21, r22 = -st, sf * ct, cf * ct
            dx = ktx * (r00 * vx + r10 * vy + r20 * vz) / m
            dy = kty * (r01 * vx + r11 * vy + r21 * vz) / m
            dz = ktz * (r02 * vx + r12 * vy + r22 * vz) / m
            nux += r00 * dx + r01 * dy + r02 * dz
            nuy += r10 * dx + r11 * dy + r12 * dz
            nuz += r20 * dx + r21 * dy + r22 * dz

        # Lift and roll/pitch references, eq. (33)-(35); C_Φd in (35) per E14, Ψ the current yaw
        den = cf * ct
        f = m * nuz / den if den > 1e-9 else -1.0
        lift_clamped = not f >= f_min  # also catches NaN
        if lift_clamped:
            f = f_min
        ux = m * nux / f
        uy = m * nuy / f
        tilt_limited = False
        s = sp * ux - cp * uy
        if s > s_max:
            s, tilt_limited = s_max, True
        elif s < -s_max:
            s, tilt_limited = -s_max, True
        phid = M.asin(s)
        s = (cp * ux + sp * uy) / M.cos(phid)
        if s > s_max:
            s, tilt_limited = s_max, True
        elif s < -s_max:
            s, tilt_limited = -s_max, True
        thd = M.asin(s)
        return PositionOutput(f, phid, thd, ref.yaw, ref.yaw_rate, ref.yaw_acc, tilt_limited, lift_clamped)

    def attitude_law(self, x: ControlInput, ref: Reference, pos: PositionOutput) -> tuple:
        """Attitude loop, eq. (38) (``full``) or (39) (``simplified``): torques (T₁, T₂, T₃) [N m] for the
        references of ``pos`` (its Ψ_d, Ψ̇_d, Ψ̈_d; ``ref`` is not used, kept for symmetry)."""
        Ix, Iy, Iz, krx, kry, krz, hIr, ka1, ka2, ka3, kb1, kb2, kb3 = self._ca
        M = self._math
        phi, th, psi = x.rpy
        dphi, dth, dpsi = x.rpy_rate
        o1, o2, o3, o4 = x.rotor_speeds
        phid, thd, psid = pos.phi_d, pos.theta_d, pos.psi_d
        # e = η̈_d + (I₃ + A_η2A_η1) q_η1 + (A_η1 + A_η2) q̇_η1; η̇_d = η̈_d = 0 for roll and pitch (§0.5);
        # yaw error not wrapped
        e1 = ka1 * (phid - phi) - kb1 * dphi
        e2 = ka2 * (thd - th) - kb2 * dth
        e3 = ka3 * (psid - psi) + kb3 * (pos.yaw_rate - dpsi)
        if self._ff:
            e3 += pos.yaw_acc
        hz = hIr * (o1 - o2 + o3 - o4)  # h = ±I_r Σ s_i Ω_i e₃ (E6, E8)
        if self._full:
            cf, sf = M.cos(phi), M.sin(phi)
            ct, st = M.cos(th), M.sin(th)
            # I R_r f_η = −I Ṙ_r η̇ − K_r R_r η̇ − (R_r η̇) × (I R_r η̇ + h), eq. (17) with E2, E8
            wx = dphi - st * dpsi
            wy = cf * dth + sf * ct * dpsi
            wz = -sf * dth + cf * ct * dpsi
            cx = -ct * dth * dpsi
            cy = -sf * dphi * dth + (cf * ct * dphi - sf * st * dth) * dpsi
            cz = -cf * dphi * dth + (-sf * ct * dphi - cf * st * dth) * dpsi
            Lx, Ly, Lz = Ix * wx, Iy * wy, Iz * wz + hz
            # T = I R_r (e − f_η) = I (R_r e + Ṙ_r η̇) + K_r ω + ω × (I ω + h),  ω = R_r η̇
            T1 = Ix * (e1 - st * e3 + cx) + krx * wx + (wy * Lz - wz * Ly)
            T2 = Iy * (cf * e2 + sf * ct * e3 + cy) + kry * wy + (wz * Lx - wx * Lz)
            T3 = Iz * (-sf * e2 + cf * ct * e3 + cz) + krz * wz + (wx * Ly - wy * Lx)
        else:
            # eq. (39): T = I (e − f_η) = I e + η̇ × (I η̇ + h)
            Lx, Ly, Lz = Ix * dphi, Iy * dth, Iz * dpsi + hz
            T1 = Ix * e1 + (dth * Lz - dpsi * Ly)
            T2 = Iy * e2 + (dpsi * Lx - dphi * Lz)
            T3 = Iz * e3 + (dphi * Ly - dth * Lx)
        return (T1, T2, T3)

    def rotor_law(self, x: ControlInput, pos: PositionOutput, T, omega_d_prev, Ts: float | None = None) -> Command:
        """Allocation (42) corrected (E15) and the rotor loop (40) solved for u (E17). ``Ts``: the rotor
        loop's period for Ω̇_d (default ``config.Ts``).

        With ``yaw_allocation="reaction"`` the yaw row of the allocation is asked for D instead of T₃.
        Derivation: over the next period the frame's yaw torque is the drag torque of the new Ω_d plus
        the motors' reaction to the rotor acceleration the law commands (Ω̇_d, the backward difference),
        D + I_r Σ (−s_i)(Ω_d,i − Ω_d,i,prev)/T_s (EQUATIONS.md §0.4; s = (+1, −1, +1, −1)). With
        Ω_d,i − Ω_d,i,prev ≈ (Ω²_d,i − Ω²_d,i,prev)/(2Ω̄) and Σ (−s_i) Ω²_d,i = D/d from (42):
        D + c (D − D_prev)/T_s = T₃ with c = I_r/(2 d Ω̄), Ω̄ = √(f/4b) the mean rotor speed and
        D_prev = d Σ (−s_i) Ω²_d,i,prev the drag torque of the previous Ω_d. Solved:
        D = (T₃ + β D_prev)/(1 + β), β = c/T_s. The paper's law (D = T₃) leaves the reaction out, which
        makes it a delayed feedback of the frame's yaw acceleration with gain ≈ c k_b per sample
        (``qsim/control/yaw_channel.py``); this law removes it. At the first sample (no Ω_d,prev, so
        Ω̇_d = 0 and no reaction) D = T₃."""
        k0, k1, k2, iku, kap1, kap2, kap3, kap4, iTs, u_min, u_max = self._cr
        if Ts is not None:
            iTs = 1.0 / Ts
        M = self._math
        o1, o2, o3, o4 = x.rotor_speeds
        T1, T2, T3 = T
        D = T3
        if self._react and omega_d_prev is not None:
            irh, dcoef = self._cy
            p1, p2, p3, p4 = omega_d_prev
            Dp = dcoef * ((p2 * p2 + p4 * p4) - (p1 * p1 + p3 * p3))
            beta = irh * iTs / M.sqrt(pos.f * self._mix[2])
            D = (T3 + beta * Dp) / (1.0 + beta)
        # Allocation, corrected eq. (42) (E15); clip Ω² at 0 before the square root
        w1, w2, w3, w4 = self.allocate((T1, T2, D), pos.f)
        zero = self._zero
        od1 = M.sqrt(w1) if w1 > 0.0 else zero
        od2 = M.sqrt(w2) if w2 > 0.0 else zero
        od3 = M.sqrt(w3) if w3 > 0.0 else zero
        od4 = M.sqrt(w4) if w4 > 0.0 else zero

        # Rotor law, eq. (40) solved for u_m (E17): u = [Ω̇_d − f_m(Ω) + κ (Ω_d − Ω)] / k_u
        if omega_d_prev is None:
            dd1 = dd2 = dd3 = dd4 = zero
        else:
            p1, p2, p3, p4 = omega_d_prev
            dd1, dd2, dd3, dd4 = (od1 - p1) * iTs, (od2 - p2) * iTs, (od3 - p3) * iTs, (od4 - p4) * iTs
        u1 = (dd1 + k0 + (k1 + k2 * o1) * o1 + kap1 * (od1 - o1)) * iku
        u2 = (dd2 + k0 + (k1 + k2 * o2) * o2 + kap2 * (od2 - o2)) * iku
        u3 = (dd3 + k0 + (k1 + k2 * o3) * o3 + kap3 * (od3 - o3)) * iku
        u4 = (dd4 + k0 + (k1 + k2 * o4) * o4 + kap4 * (od4 - o4)) * iku
        s1 = not u_min <= u1 <= u_max
        s2 = not u_min <= u2 <= u_max
        s3 = not u_min <= u3 <= u_max
        s4 = not u_min <= u4 <= u_max
        if s1 or s2 or s3 or s4:
            u1 = u_min if u1 < u_min else u_max if u1 > u_max else u1
            u2 = u_min if u2 < u_min else u_max if u2 > u_max else u2
            u3 = u_min if u3 < u_min else u_max if u3 > u_max else u3
            u4 = u_min if u4 < u_min else u_max if u4 > u_max else u4

        return Command(
            (u1, u2, u3, u4), (od1, od2, od3, od4), pos.f, (T1, T2, T3), (pos.phi_d, pos.theta_d, pos.psi_d),
            pos.tilt_limited, pos.lift_clamped, (s1, s2, s3, s4),
        )

    def step(self, x: ControlInput, ref: Reference, run_position: bool = True, run_attitude: bool = True) -> Command:
        """One rotor-loop sample with the stored Ω_d of the previous sample; updates it and the counters.

        Multi-rate (paper Section 8): ``run_position`` / ``run_attitude`` False hold the position loop's
        outputs (f, Φ_d, Θ_d) and the attitude loop's torques from their last run; the rotor loop (40) runs
        every call. With both True (default) this is :meth:`compute`.

        In float64 with ``impl="fast"`` one call of the compiled kernel (``qsim/control/_kernels.py``) does
        all of it, bit-identical to the Python methods (:meth:`_step_python`, the reference)."""
        kern = self._kern
        if kern is None:
            return self._step_python(x, ref, run_position, run_attitude)
        r = kern(self._w, run_position, run_attitude, *x.position_W, *x.velocity_W, *x.rpy, *x.rpy_rate,
                 *x.rotor_speeds, *ref.pos, *ref.vel, *ref.acc, ref.yaw, ref.yaw_rate, ref.yaw_acc)
        self._odp = r[1]
        return _new_tuple(Command, r)

    def _step_python(self, x: ControlInput, ref: Reference, run_position: bool, run_attitude: bool) -> Command:
        """:meth:`step` in Python: the law's methods in order (float32, and the kernel's reference)."""
        if self._f32:
            x, ref = self._cast(x, ref)
        w = self._w
        if run_position or self._pos is None:
            self._pos = pos = self.position_law(x, ref)
            if pos.tilt_limited:
                w[_S_CNT + 1] += 1.0
            if pos.lift_clamped:
                w[_S_CNT + 2] += 1.0
        if run_attitude or self._T is None:
            self._T = self.attitude_law(x, ref, self._pos)
        cmd = self.rotor_law(x, self._pos, self._T, self._odp)
        self._odp = cmd.omega_d
        w[_S_CNT] += 1.0
        sat = cmd.saturated
        if sat[0] or sat[1] or sat[2] or sat[3]:
            w[_S_CNT + 3] += 1.0
            for i in range(4):
                w[_S_CNT + 4 + i] += sat[i]
        return cmd
