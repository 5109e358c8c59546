"""The paper's analytic model: full eq. (10) with friction, gyroscopic term and motor dynamics (14),
and the simplified eq. (12); and :class:`AnalyticPlant`, which integrates either with RK4.

State vector x (16,), the paper's state:
    x[0:3]   ζ   CoG position in K_E [m]
    x[3:6]   ζ̇   CoG velocity in K_E [m/s]
    x[6:9]   η   (Φ, Θ, Ψ) Z-Y-X angles [rad]
    x[9:12]  η̇   Euler-angle rates [rad/s]
    x[12:16] Ω   rotor speed magnitudes relative to the frame [rad/s]
Input u (4,): motor voltages u_m,i [V].

The functions are pure and written with scalar ``math`` (a 16-state right-hand side is dominated by
per-call overhead in numpy). Corrections to the printed equations are marked with their erratum
number, explained in docs/equations.md §1.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from qsim.params import SPIN, QuadParams
from qsim.plant.base import PlantState, check_reset_args, steps_per_interval
from qsim.kinematics import (
    R_r, R_r_dot, R_r_inv, R_t, quat_from_rpy, rr_apply, rr_dot_apply, rr_inv_apply, rt_entries,
)

__all__ = [
    "full_dynamics",
    "simplified_dynamics",
    "rotor_forces",
    "specific_force",
    "AnalyticPlant",
    "GYRO_SIGNS",
]

# h = gyro_sign · I_r Σ s_i Ω_i e₃. "physical" (docs/equations.md §0.2, E6): h = −I_r Ω_r e₃, T_g = I_r Ω_r (q, −p, 0).
# "paper": the printed (9), h = +I_r Ω_r e₃, which is not physical with the spins that (8) implies.
GYRO_SIGNS = {"physical": 1.0, "paper": -1.0}


class _C(NamedTuple):
    m: float
    g: float
    l: float
    Ix: float
    Iy: float
    Iz: float
    Ktx: float
    Kty: float
    Ktz: float
    Krx: float
    Kry: float
    Krz: float
    b: float
    d: float
    Ir: float
    k0: float
    k1: float
    k2: float
    ku: float


@lru_cache(maxsize=64)
def _coeffs(p: QuadParams) -> _C:
    v, r = p.vehicle, p.rotor
    return _C(v.m, v.g, v.l, v.Ix, v.Iy, v.Iz, *v.Kt, *v.Kr, r.b, r.d, r.Ir, r.k_omega0, r.k_omega1, r.k_omega2, r.k_u)


def rotor_forces(omega, p: QuadParams) -> tuple[float, float, float, float]:
    """Eq. (8): (T₁, T₂, T₃, f) from rotor speeds Ω (4,) [rad/s]; torques in K_H [N m], lift [N]."""
    c = _coeffs(p)
    w1, w2, w3, w4 = (o * o for o in omega)
    return (
        c.l * c.b * (w4 - w2),
        c.l * c.b * (w3 - w1),
        c.d * (w2 + w4 - w1 - w3),
        c.b * (w1 + w2 + w3 + w4),
    )


def _motor_accel(c: _C, o: float, u: float) -> float:
    # eq. (14). k_Ω,0 is a friction term: it stops a rotor but cannot spin it backwards.
    a = c.ku * u - c.k0 - c.k1 * o - c.k2 * o * o
    if o <= 0.0 and a < 0.0:
        return 0.0
    return a


def full_dynamics(x, u, p: QuadParams, *, gyro: str = "physical", rotor_coupling: bool = False) -> np.ndarray:
    """ẋ of the full model, eq. (10) corrected (E3, E4, E8) with the motor dynamics (14).

    Written as ω = R_r η̇, ω̇ = I⁻¹[T − K_r ω − ω × (I ω + h)], η̈ = R_r⁻¹(ω̇ − Ṙ_r η̇), which is
    eq. (10)'s rotational row solved for η̈ (docs/equations.md §2.4).

    ``rotor_coupling=True`` adds what (10) leaves out and MuJoCo's multibody rotors have
    (docs/equations.md §0.4): the yaw reaction to rotor acceleration, −I_r Σ s_i Ω̇_i about z_B, and the
    frame's yaw acceleration entering the rotors' relative speed, Ω̇_i = (14) − s_i ṙ.
    """
    c = _coeffs(p)
    hs = GYRO_SIGNS[gyro]
    (_, _, _, vx, vy, vz, phi, th, psi, dphi, dth, dpsi, o1, o2, o3, o4) = x.tolist() if isinstance(x, np.ndarray) else x
    u1, u2, u3, u4 = u
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rt_entries(cf, sf, ct, st, cp, sp)  # R_t, eq. (1)
    # eq. (8)
    w1, w2, w3, w4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    f = c.b * (w1 + w2 + w3 + w4)
    T1 = c.l * c.b * (w4 - w2)
    T2 = c.l * c.b * (w3 - w1)
    T3 = c.d * (w2 + w4 - w1 - w3)
    # translational row of (10), corrected (E4): m ζ̈ = R_t F − R_t K_t R_tᵀ ζ̇ − m G
    bx = r00 * vx + r10 * vy + r20 * vz
    by = r01 * vx + r11 * vy + r21 * vz
    bz = r02 * vx + r12 * vy + r22 * vz
    Fx, Fy, Fz = -c.Ktx * bx, -c.Kty * by, f - c.Ktz * bz
    im = 1.0 / c.m
    ax = (r00 * Fx + r01 * Fy + r02 * Fz) * im
    ay = (r10 * Fx + r11 * Fy + r12 * Fz) * im
    az = (r20 * Fx + r21 * Fy + r22 * Fz) * im - c.g
    wx, wy, wz = rr_apply(cf, sf, ct, st, dphi, dth, dpsi)  # ω = R_r η̇, eq. (2)-(3)
    hz = hs * c.Ir * (o1 - o2 + o3 - o4)  # h = ±I_r Σ s_i Ω_i e₃ (E6, E8)
    Lx, Ly, Lz = c.Ix * wx, c.Iy * wy, c.Iz * wz + hz
    mx = T1 - c.Krx * wx - (wy * Lz - wz * Ly)
    my = T2 - c.Kry * wy - (wz * Lx - wx * Lz)
    mz = T3 - c.Krz * wz - (wx * Ly - wy * Lx)
    a1, a2, a3, a4 = _motor_accel(c, o1, u1), _motor_accel(c, o2, u2), _motor_accel(c, o3, u3), _motor_accel(c, o4, u4)
    dwx = mx / c.Ix
    dwy = my / c.Iy
    if rotor_coupling:
        # I_z ṙ + I_r Σ s_i Ω̇_i = m_z with Ω̇_i = a_i − s_i ṙ (axisymmetric rotors; I_z includes them).
        dwz = (mz - c.Ir * (a1 - a2 + a3 - a4)) / (c.Iz - 4.0 * c.Ir)
        a1, a2, a3, a4 = a1 - dwz, a2 + dwz, a3 - dwz, a4 + dwz
    else:
        dwz = mz / c.Iz
    # η̈ = R_r⁻¹ (ω̇ − Ṙ_r η̇) (E2 for Ṙ_r η̇, E1 for R_r⁻¹)
    cx, cy, cz = rr_dot_apply(cf, sf, ct, st, dphi, dth, dphi, dth, dpsi)
    ddphi, ddth, ddpsi = rr_inv_apply(cf, sf, ct, st / ct, dwx - cx, dwy - cy, dwz - cz)
    return np.array((vx, vy, vz, ax, ay, az, dphi, dth, dpsi, ddphi, ddth, ddpsi, a1, a2, a3, a4))


def simplified_dynamics(x, u, p: QuadParams, *, gyro: str = "physical") -> np.ndarray:
    """ẋ of the simplified model, eq. (12) corrected (E5, E7): K_t = K_r = 0, R_r ≈ I, Ṙ_r ≈ 0.

    With h_z = ±I_r Σ s_i Ω_i (E6): I_x Φ̈ = Θ̇Ψ̇(I_y − I_z) − Θ̇ h_z + T₁,
    I_y Θ̈ = Ψ̇Φ̇(I_z − I_x) + Φ̇ h_z + T₂, I_z Ψ̈ = Φ̇Θ̇(I_x − I_y) + T₃. Motors follow (14).
    """
    c = _coeffs(p)
    hs = GYRO_SIGNS[gyro]
    (_, _, _, vx, vy, vz, phi, th, psi, dphi, dth, dpsi, o1, o2, o3, o4) = x.tolist() if isinstance(x, np.ndarray) else x
    u1, u2, u3, u4 = u
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    w1, w2, w3, w4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    f = c.b * (w1 + w2 + w3 + w4)
    T1 = c.l * c.b * (w4 - w2)
    T2 = c.l * c.b * (w3 - w1)
    T3 = c.d * (w2 + w4 - w1 - w3)
    fm = f / c.m
    hz = hs * c.Ir * (o1 - o2 + o3 - o4)
    return np.array(
        (
            vx, vy, vz,
            (cf * st * cp + sf * sp) * fm,
            (cf * st * sp - sf * cp) * fm,
            cf * ct * fm - c.g,
            dphi, dth, dpsi,
            (dth * dpsi * (c.Iy - c.Iz) - dth * hz + T1) / c.Ix,
            (dpsi * dphi * (c.Iz - c.Ix) + dphi * hz + T2) / c.Iy,
            (dphi * dth * (c.Ix - c.Iy) + T3) / c.Iz,
            _motor_accel(c, o1, u1), _motor_accel(c, o2, u2), _motor_accel(c, o3, u3), _motor_accel(c, o4, u4),
        )
    )


def specific_force(x, xdot, p: QuadParams) -> np.ndarray:
    """Ideal accelerometer reading in K_S at the IMU (eq. (54)-(55) with E20, z up):
    a_s = A_sᵀ (a + β × p_s + ω × (ω × p_s) + R_tᵀ G), a = R_tᵀ ζ̈, β = ω̇ = R_r η̈ + Ṙ_r η̇."""
    x = np.asarray(x, dtype=float)
    xdot = np.asarray(xdot, dtype=float)
    eta, deta, ddeta = x[6:9], x[9:12], xdot[9:12]
    R = R_t(eta)
    a_B = R.T @ (xdot[3:6] + np.array([0.0, 0.0, p.vehicle.g]))
    w = R_r(eta) @ deta
    beta = R_r(eta) @ ddeta + R_r_dot(eta, deta) @ deta
    ps = np.asarray(p.imu.position_B)
    A_s = R_t(p.imu.rpy)
    return A_s.T @ (a_B + _cross(beta, ps) + _cross(w, _cross(w, ps)))


def _cross(a, b) -> np.ndarray:
    """a × b of two 3-vectors: the products and differences np.cross forms (the same bits), without its
    general-shape machinery (≈ 25 µs a call, a third of :func:`specific_force`)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


class AnalyticPlant:
    """Integrates the analytic model with classic RK4 at a fixed step (default 1 ms).

    Args:
        params: vehicle parameters (default Table 2, ``paper`` set).
        dt: RK4 step [s].
        model: ``"full"`` (eq. (10) + (14)) or ``"simplified"`` (eq. (12) + (14)).
        gyro: ``"physical"`` (default, docs/equations.md §0.2) or ``"paper"`` (printed (9)).
        rotor_coupling: add the rotor-inertia couplings of docs/equations.md §0.4 (off = the paper's (10)).

    Voltages passed to :meth:`step` are clipped to [u_min, u_max] of the parameters (the driver's limits).
    """

    def __init__(
        self,
        params: QuadParams | None = None,
        dt: float = 1e-3,
        *,
        model: str = "full",
        gyro: str = "physical",
        rotor_coupling: bool = False,
    ) -> None:
        self.params = params if params is not None else QuadParams()
        if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
            raise ValueError(f"AnalyticPlant: dt must be a positive number of seconds, got {dt!r}")
        if model not in ("full", "simplified"):
            raise ValueError(f"AnalyticPlant: model must be 'full' or 'simplified', got {model!r}")
        if gyro not in GYRO_SIGNS:
            raise ValueError(f"AnalyticPlant: gyro must be one of {', '.join(GYRO_SIGNS)}, got {gyro!r}")
        if rotor_coupling and model != "full":
            raise ValueError("AnalyticPlant: rotor_coupling is only defined for model='full'")
        self.dt = float(dt)
        self.model = model
        if model == "full":
            self._f = lambda x, u: full_dynamics(x, u, self.params, gyro=gyro, rotor_coupling=rotor_coupling)
        else:
            self._f = lambda x, u: simplified_dynamics(x, u, self.params, gyro=gyro)
        self._u = [self.params.hover_voltage] * 4
        self.reset()

    def reset(self, position=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
              body_rates=(0.0, 0.0, 0.0), rotor_speeds=None) -> None:
        pos, eta, vel, w, om = check_reset_args(position, rpy, velocity, body_rates, rotor_speeds, self.params.hover_speed)
        deta = (R_r_inv(eta) @ np.asarray(w)).tolist()
        self.x = np.array(pos + vel + eta + deta + om, dtype=float)
        self.t = 0.0
        self._u = [self.params.hover_voltage] * 4

    @property
    def time(self) -> float:
        return self.t

    @time.setter
    def time(self, t: float) -> None:
        """Set the clock (after :meth:`reset`, which restarts it at 0: the linearisation sets a state mid-run)."""
        self.t = float(t)

    @property
    def held_voltages(self) -> tuple:
        """The voltages the motors hold now (clipped to the driver's limits; :meth:`hold` sets them): what the
        accelerometer's acceleration is evaluated with until the next step."""
        return tuple(self._u)

    def hold(self, u_volts) -> None:
        """Hold these voltages (clipped to the driver's limits) without stepping; :attr:`state`
        (accelerometer) is evaluated with them."""
        lo, hi = self.params.rotor.u_min, self.params.rotor.u_max
        self._u = [min(hi, max(lo, float(v))) for v in u_volts]

    def step(self, u_volts, dt: float) -> None:
        n = steps_per_interval(dt, self.dt)
        self.hold(u_volts)
        u = self._u
        h = self.dt
        f = self._f
        x = self.x
        for _ in range(n):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self.x = x
        self.t += n * h

    @property
    def state(self) -> PlantState:
        x = self.x
        xdot = self._f(x, self._u)
        eta = x[6:9].copy()
        return PlantState(
            t=self.t,
            position_W=x[0:3].copy(),
            velocity_W=x[3:6].copy(),
            rpy=eta,
            rpy_rate=x[9:12].copy(),
            omega_B=R_r(eta) @ x[9:12],
            rotor_speeds=x[12:16].copy(),
            specific_force_S=specific_force(x, xdot, self.params),
            quat_WB=quat_from_rpy(eta),
        )
