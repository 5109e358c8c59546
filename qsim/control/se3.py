"""Geometric tracking control on SE(3): T. Lee, M. Leok, N. H. McClamroch, "Geometric tracking control of a
quadrotor UAV on SE(3)", 49th IEEE CDC, 2010 (arXiv:1003.2005; equation numbers below are the paper's).

The baseline RotorPy and PX4 users know, on qsim's motors: its lift f and body torques M go through the paper's
allocation inverse (42) (E15) and rotor law (40) (E17) to voltages (:class:`~qsim.control.api.RotorMixer`, the
compiled functions the backstepping controller runs).

Frames: qsim's K_E has z **up** (docs/equations.md §2.1), Lee et al.'s inertial frame z down; with e₃ up the thrust is
+f R e₃ and gravity −m g e₃, so the signs of g below are flipped against the paper, nothing else. R = R_t(η) (eq.
(1), K_H → K_E), Ω = ω_B = R_r(η) η̇ (eq. (3)), J = diag(I_x, I_y, I_z) of the controller's nominal model.

    e_x = x − x_d,  e_v = v − v_d                                                   (6), (7)
    F = −k_x e_x − k_v e_v + m g e₃ + m ẍ_d;  b₃c = F / ‖F‖                           (12), z up
    b₁d = (cos Ψ_d, sin Ψ_d, 0);  b₂c = b₃c × b₁d / ‖b₃c × b₁d‖;  R_c = [b₂c × b₃c, b₂c, b₃c]   (13)-(14)
    f = F · R e₃                                                                    (15), z up
    e_R = ½ (R_cᵀ R − Rᵀ R_c)^∨,  e_Ω = Ω − Rᵀ R_c Ω_c                               (10), (11)
    M = −k_R e_R − k_Ω e_Ω + Ω × J Ω − J (Ω̂ Rᵀ R_c Ω_c − Rᵀ R_c Ω̇_c)                (16)

Ω_c = (R_cᵀ Ṙ_c)^∨ needs the jerk of the reference. A flat-output trajectory (:mod:`qsim.guidance.trajectory`)
gives it (``ref.jerk``, and ``ref.snap`` for Ω̇_c): then Ω_c and Ω̇_c are the derivatives of R_c along the reference
with the feedback part of F held (the flatness map of Mellinger & Kumar, ICRA 2011, eq. (7)-(8), in Lee's R_c):
with n = ‖F‖/m, b₃ = b₃c, x_C = b₁d, y_C = (−sin Ψ_d, cos Ψ_d, 0), u = b₃ × x_C,

    ḃ₃ = (ξ⃛_d − (b₃·ξ⃛_d) b₃) / n,   Ω_c,1 = −b₂c·ḃ₃,   Ω_c,2 = b₁c·ḃ₃,   Ω_c,3 = −b₁c·u̇ / ‖u‖,
    u̇ = ḃ₃ × x_C + Ψ̇_d b₃ × y_C                                                       (flat map, rates)
    b̈₃ = (ξ⁗_d − n̈ b₃ − 2 ṅ ḃ₃) / n,  ṅ = b₃·ξ⃛_d,  n̈ = ḃ₃·ξ⃛_d + b₃·ξ⁗_d,
    Ω̇_c,1 = Ω_c,3 Ω_c,2 − b₂c·b̈₃,   Ω̇_c,2 = −Ω_c,3 Ω_c,1 + b₁c·b̈₃,
    Ω̇_c,3 = −(ḃ₁·u̇ + b₁c·ü)/‖u‖ + (b₁c·u̇)(b₂c·u̇)/‖u‖²,  ḃ₁ = −Ω_c,2 b₃ + Ω_c,3 b₂c,
    ü = b̈₃ × x_C + 2Ψ̇_d ḃ₃ × y_C + b₃ × (Ψ̈_d y_C − Ψ̇_d² x_C)                           (accelerations)

exact on the reference (e_x = e_v = 0, where F/m = ξ̈_d + g e₃); for a level circle at speed v with the heading
on the tangent Ω_c = ω (0, −sin α, cos α), ω = v/r, tan α = v²/(r g), and Ω̇_c = 0. Without a jerk (the reference
filter W(s) gives none) Ω_c = (0, 0, Ψ̇_d) and Ω̇_c = (0, 0, Ψ̈_d) (exact in hover, an approximation when the
reference accelerates); a jerk without a snap keeps Ω̇_c = (0, 0, Ψ̈_d). Either way the law is (16) as printed:
Ω_c is transported by Rᵀ R_c in e_Ω and in Ω̂ Rᵀ R_c Ω_c, and Ω̇_c is fed forward. (RotorPy's ``SE3Control`` takes
the same Ω_c = (0, 0, Ψ̇_d) but drops both: e_Ω = Ω − (0, 0, Ψ̇_d) without the transport and
M = J(−k_R e_R − k_Ω e_Ω) + Ω × JΩ, no Ω̂ Rᵀ R_c Ω_c and no Ω̇_c term.) The rotors' gyroscopic torque is not
modelled by the law (the paper's baseline); f is kept ≥ 0 (rotors do not reverse).

Optional integral term (``integral_gain`` k_i > 0 [1/s³], default 0: the law above exactly): F gains
−m k_i χ, χ = ∫ e_x dt (forward Euler over the control period, after each sample), so a steady force leaves no
offset; per axis the translational loop becomes s³ + (k_v/m) s² + (k_x/m) s + k_i, Hurwitz for
k_i < k_v k_x / m² (10.5 1/s³ with the default gains). Anti-windup: χ is held on a sample whose motor voltage
was clipped or whose f was clamped at 0, and |k_i χ| ≤ ``integral_limit`` [m/s²] per axis.

The recorded ``rpy_d`` are R_c's own Z-Y-X angles (:func:`qsim.kinematics.rpy_from_R`), the yaw put on Ψ_d's
continuous branch; R_c's yaw differs from Ψ_d when R_c is tilted (b₁c is b₂c × b₃c, not b₁d: 11.1° apart at 35°
of tilt 45° off the heading, at most 11.4° at 35°).

Gains from natural frequencies and damping: k_x = m ω_x², k_v = 2 ζ_x m ω_x; per body axis i,
k_R,i = J_i ω_R,i², k_Ω,i = 2 ζ_R J_i ω_R,i (diagonal gains, as the paper allows for J diagonal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from qsim.control.api import ControlOutput, RotorMixer

__all__ = ["SE3Controller", "SE3Settings", "vee_error", "flat_rates"]


def _positive(name: str, v, n: int | None = None):
    vals = v if n is not None else (v,)
    try:
        vals = tuple(float(a) for a in vals)
    except (TypeError, ValueError):
        vals = ()
    if (n is not None and len(vals) != n) or not vals or not all(math.isfinite(a) and a > 0 for a in vals):
        what = f"{n} positive numbers" if n else "a positive number"
        raise ValueError(f"controller_settings.{name}: expected {what}, got {v!r}")
    return vals if n is not None else vals[0]


@dataclass(frozen=True)
class SE3Settings:
    """``controller_settings`` of ``controller = "se3"``.

    position_frequency [rad/s], position_damping [-]: k_x = m ω², k_v = 2 ζ m ω.
    attitude_frequency [rad/s] per body axis (roll, pitch, yaw), attitude_damping [-]: k_R, k_Ω per axis.
    acc_feedforward: use ẍ_d and Ψ̈_d (True).  yaw_allocation: ``"paper"`` or ``"reaction"`` (as backstepping's).
    jerk_feedforward: with acc_feedforward, Ω_c from the reference's jerk and Ω̇_c from its snap when it has them
        (True; the module docstring's flatness map). False (or a reference without them): Ω_c = (0, 0, Ψ̇_d).
    integral_gain [1/s³]: k_i of the optional integral term on e_x (0: none, the paper's law); integral_limit
        [m/s²]: its anti-windup bound on |k_i χ| per axis.
    """

    position_frequency: float = 1.8
    position_damping: float = 0.9
    attitude_frequency: tuple = (10.0, 10.0, 10.0)
    attitude_damping: float = 1.0
    acc_feedforward: bool = True
    yaw_allocation: str = "paper"
    jerk_feedforward: bool = True
    integral_gain: float = 0.0
    integral_limit: float = 4.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_frequency", _positive("position_frequency", self.position_frequency))
        object.__setattr__(self, "position_damping", _positive("position_damping", self.position_damping))
        object.__setattr__(self, "attitude_frequency", _positive("attitude_frequency", self.attitude_frequency, 3))
        object.__setattr__(self, "attitude_damping", _positive("attitude_damping", self.attitude_damping))
        if not isinstance(self.acc_feedforward, bool):
            raise ValueError(f"controller_settings.acc_feedforward: expected true or false, got {self.acc_feedforward!r}")
        if not isinstance(self.jerk_feedforward, bool):
            raise ValueError(f"controller_settings.jerk_feedforward: expected true or false, "
                             f"got {self.jerk_feedforward!r}")
        ki = self.integral_gain
        if isinstance(ki, bool) or not isinstance(ki, (int, float)) or not (math.isfinite(ki) and ki >= 0):
            raise ValueError(f"controller_settings.integral_gain: expected a number ≥ 0 [1/s³], got {ki!r}")
        object.__setattr__(self, "integral_gain", float(ki))
        object.__setattr__(self, "integral_limit", _positive("integral_limit", self.integral_limit))
        if self.yaw_allocation not in ("paper", "reaction"):
            raise ValueError(f"controller_settings.yaw_allocation: expected 'paper' or 'reaction', "
                             f"got {self.yaw_allocation!r}")


def _R(phi: float, th: float, psi: float):
    """R_t(η) of eq. (1) (Z-Y-X), rows: :func:`qsim.kinematics.rt_entries`."""
    from qsim.kinematics import rt_entries  # compiled kinematics: loaded with the first step, not with the settings

    r = rt_entries(math.cos(phi), math.sin(phi), math.cos(th), math.sin(th), math.cos(psi), math.sin(psi))
    return (r[0:3], r[3:6], r[6:9])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a):
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    return (a[0] / n, a[1] / n, a[2] / n)


def _mtm(A, B):
    """Aᵀ B for 3×3 row tuples."""
    return tuple(tuple(sum(A[k][i] * B[k][j] for k in range(3)) for j in range(3)) for i in range(3))


def _mv(A, v):
    return tuple(A[i][0] * v[0] + A[i][1] * v[1] + A[i][2] * v[2] for i in range(3))


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def flat_rates(n: float, b1, b2, b3, yaw: float, yaw_rate: float, yaw_acc: float, jerk, snap=None):
    """(Ω_c, Ω̇_c) in R_c's axes from the flatness map of the module docstring: n = ‖F‖/m [m/s²], R_c's columns b₁c,
    b₂c, b₃c, Ψ_d and its rates, the jerk ξ⃛_d [m/s³] and optionally the snap ξ⁗_d [m/s⁴] in K_E. Ω̇_c is None
    without a snap."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    xC, yC = (cy, sy, 0.0), (-sy, cy, 0.0)
    j = jerk
    nd = _dot(b3, j)
    db3 = tuple((j[i] - nd * b3[i]) / n for i in range(3))
    u = _cross(b3, xC)
    mu = math.sqrt(_dot(u, u))
    c1, c2 = _cross(db3, xC), _cross(b3, yC)
    du = tuple(c1[i] + yaw_rate * c2[i] for i in range(3))
    w1, w2, w3 = -_dot(b2, db3), _dot(b1, db3), -_dot(b1, du) / mu
    if snap is None:
        return (w1, w2, w3), None
    s = snap
    ndd = _dot(db3, j) + _dot(b3, s)
    ddb3 = tuple((s[i] - ndd * b3[i] - 2.0 * nd * db3[i]) / n for i in range(3))
    dw1 = w3 * w2 - _dot(b2, ddb3)
    dw2 = -w3 * w1 + _dot(b1, ddb3)
    db1 = tuple(-w2 * b3[i] + w3 * b2[i] for i in range(3))
    d1, d2 = _cross(ddb3, xC), _cross(db3, yC)
    ddxC = (yaw_acc * yC[0] - yaw_rate * yaw_rate * xC[0], yaw_acc * yC[1] - yaw_rate * yaw_rate * xC[1], 0.0)
    d3 = _cross(b3, ddxC)
    ddu = tuple(d1[i] + 2.0 * yaw_rate * d2[i] + d3[i] for i in range(3))
    b1du = _dot(b1, du)
    dw3 = -(_dot(db1, du) + _dot(b1, ddu)) / mu + b1du * _dot(b2, du) / (mu * mu)
    return (w1, w2, w3), (dw1, dw2, dw3)


def vee_error(Rc, R):
    """e_R = ½ (R_cᵀ R − Rᵀ R_c)^∨, eq. (10) (rows of 3×3 rotations)."""
    E = _mtm(Rc, R)  # R_cᵀ R; (R_cᵀ R − (R_cᵀ R)ᵀ)^∨
    return (0.5 * (E[2][1] - E[1][2]), 0.5 * (E[0][2] - E[2][0]), 0.5 * (E[1][0] - E[0][1]))


class SE3Controller:
    """Lee, Leok and McClamroch's geometric tracking controller (see the module docstring)."""

    Settings = SE3Settings
    series = {
        "se3_attitude_error": (3, "-", "K_H", "e_R = ½(R_cᵀR − RᵀR_c)^∨, eq. (10)"),
        "se3_rate_error": (3, "rad/s", "K_H", "e_Ω = Ω − RᵀR_cΩ_c, eq. (11)"),
    }

    def __init__(self, params, Ts: float, settings: SE3Settings | None = None) -> None:
        s = settings or SE3Settings()
        self.settings = s
        v = params.vehicle
        self.m, self.g = v.m, v.g
        self.J = (v.Ix, v.Iy, v.Iz)
        w, z = s.position_frequency, s.position_damping
        self.kx, self.kv = v.m * w * w, 2.0 * z * v.m * w
        self.kR = tuple(J * wr * wr for J, wr in zip(self.J, s.attitude_frequency))
        self.kW = tuple(2.0 * s.attitude_damping * J * wr for J, wr in zip(self.J, s.attitude_frequency))
        self.mixer = RotorMixer(params, Ts, s.yaw_allocation)
        self.Ts = Ts
        self.integral = [0.0, 0.0, 0.0]  # χ = ∫ e_x dt [m s] (integral_gain > 0)

    @property
    def omega_d_prev(self):
        """Ω_d of the previous sample (the mixer's rotor law differentiates it): the state between samples."""
        return self.mixer.omega_d_prev

    @omega_d_prev.setter
    def omega_d_prev(self, value) -> None:
        self.mixer.omega_d_prev = None if value is None else tuple(float(v) for v in value)

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of :meth:`get_state`'s entries."""
        return ("Omega_d1", "Omega_d2", "Omega_d3", "Omega_d4", *(("chi_x", "chi_y", "chi_z") if self.settings.integral_gain else ()))

    def get_state(self):
        """The state kept between samples, for linearisation (:mod:`qsim.analysis`): the mixer's Ω_d of the previous
        sample [rad/s] (NaN before the first) and, with the integral term, χ (3)."""
        od = self.mixer.omega_d_prev
        return np.array([*(od if od is not None else (math.nan,) * 4), *(self.integral if self.settings.integral_gain else ())], float)

    def set_state(self, v) -> None:
        """Set :meth:`get_state`'s entries."""
        v = [float(a) for a in v]
        self.omega_d_prev = v[0:4]
        if self.settings.integral_gain:
            self.integral = v[4:7]

    def reset(self) -> None:
        self.mixer.omega_d_prev = None
        self.integral = [0.0, 0.0, 0.0]

    def law(self, state, ref):
        """f [N], M (3,) [N m] in K_H, R_c (rows), e_R, e_Ω: eq. (6)-(16) as in the module docstring."""
        m, g, kx, kv = self.m, self.g, self.kx, self.kv
        x, v, (phi, th, psi) = state.position_W, state.velocity_W, state.rpy
        ff = self.settings.acc_feedforward
        a = ref.acc if ff else (0.0, 0.0, 0.0)
        ex = [x[i] - ref.pos[i] for i in range(3)]  # (6)
        ev = [v[i] - ref.vel[i] for i in range(3)]  # (7)
        F = [-kx * ex[i] - kv * ev[i] + m * a[i] for i in range(3)]
        ki = self.settings.integral_gain
        if ki != 0.0:
            F = [F[i] - m * ki * self.integral[i] for i in range(3)]
        F[2] += m * g  # (12), z up: −(−k_x e_x − k_v e_v − m g e₃ + m ẍ_d) with e₃ down
        R = _R(phi, th, psi)
        Re3 = (R[0][2], R[1][2], R[2][2])
        f = max(0.0, F[0] * Re3[0] + F[1] * Re3[1] + F[2] * Re3[2])  # (15)
        b3 = _unit(F) if any(F) else Re3
        b1d = (math.cos(ref.yaw), math.sin(ref.yaw), 0.0)
        c = _cross(b3, b1d)
        b2 = _unit(c) if any(c) else (R[0][1], R[1][1], R[2][1])  # b₁d ∥ b₃c: keep the current b₂
        b1 = _cross(b2, b3)  # (14)
        Rc = tuple((b1[i], b2[i], b3[i]) for i in range(3))
        eR = vee_error(Rc, R)  # (10)
        Om = state.omega_B
        RtRc = _mtm(R, Rc)  # Rᵀ R_c
        Om_c, dOm_c = (0.0, 0.0, ref.yaw_rate), (0.0, 0.0, ref.yaw_acc if ff else 0.0)
        jerk = getattr(ref, "jerk", None) if ff and self.settings.jerk_feedforward else None
        nF = math.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2]) / m
        if jerk is not None and nF > 1e-9 and any(c):  # the flatness map (module docstring)
            Om_c, dOm = flat_rates(nF, b1, b2, b3, ref.yaw, ref.yaw_rate, ref.yaw_acc, jerk, getattr(ref, "snap", None))
            if dOm is not None:
                dOm_c = dOm
        Wc = _mv(RtRc, Om_c)  # Rᵀ R_c Ω_c
        dWc = _mv(RtRc, dOm_c)  # Rᵀ R_c Ω̇_c
        eW = tuple(Om[i] - Wc[i] for i in range(3))  # (11)
        J = self.J
        JOm = (J[0] * Om[0], J[1] * Om[1], J[2] * Om[2])
        gyro = _cross(Om, JOm)  # Ω × JΩ
        OWc = _cross(Om, Wc)  # Ω̂ Rᵀ R_c Ω_c
        M = tuple(-self.kR[i] * eR[i] - self.kW[i] * eW[i] + gyro[i] - J[i] * (OWc[i] - dWc[i]) for i in range(3))  # (16)
        return f, M, Rc, eR, eW

    def step(self, state, ref) -> ControlOutput:
        f, M, Rc, eR, eW = self.law(state, ref)
        u, od, sat = self.mixer.mix(f, M, state.rotor_speeds)
        ki = self.settings.integral_gain
        if ki != 0.0 and f > 0.0 and not sat:  # the integral term's χ, held while limited (anti-windup)
            bound = self.settings.integral_limit / ki
            for i in range(3):
                chi = self.integral[i] + self.Ts * (state.position_W[i] - ref.pos[i])
                self.integral[i] = min(bound, max(-bound, chi))
        from qsim.kinematics import rpy_from_R, wrap_angle

        phi_c, th_c, psi_c = rpy_from_R(Rc)  # R_c's own Z-Y-X angles, the yaw on Ψ_d's branch
        rpy_d = (phi_c, th_c, ref.yaw + wrap_angle(psi_c - ref.yaw))
        return ControlOutput(u, od, f, M, rpy_d, sat, {"se3_attitude_error": eR, "se3_rate_error": eW})
