"""The backstepping control law of Section 4.2, one compiled function per equation (corrected per
docs/equations.md §2.5), and the controller's step that chains them.

    position_law: eq. (28), (16) and the lift / roll-pitch references (33)-(35)   (E10-E12, E14);
                  with the ``integral`` variant the integral backstepping term (docs/integral_backstepping.md)
    integrate_position, integrate_yaw: the integral variant's χ = ∫ q₁ dt, with its anti-windup
    attitude_law: eq. (38) with f_η of (17) (``full``) or eq. (39) (``simplified``) (E2, E6, E8)
    yaw_drag_demand: the yaw torque (42) asks of the drag: T₃, or with the reaction-aware allocation T₃ less
                  the motors' reaction to the commanded rotor acceleration (issue 18)
    allocate:     eq. (42) corrected, the exact inverse of (8)                     (E15)
    rotor_law:    eq. (40) solved for the voltages, κ of (43)                      (E17)
    step:         the four in order, with the multi-rate holds and the counters

These functions are what :class:`~qsim.control.Backstepping` runs: its methods ``position_law``,
``attitude_law``, ``allocate`` and ``rotor_law`` call them, and its ``step`` calls :func:`step` (one compiled
call) unless a method is overridden (then it chains the methods in Python). An edit here changes ``qsim run``.

Constants ``c`` (and the step's state) are one array whose layout is named below (``C_*``, ``S_*``). Its dtype
is the controller's precision: float64, or float32 for the float32 mode, in which every value of the law
(inputs cast on entry, constants, intermediate results) is float32; typed literals come from
:func:`qsim._jit.like`. Counters are kept in a separate float64 array ``n``.
"""

from __future__ import annotations

import math

from qsim._jit import asin, cos, kernel, like, sin, sqrt
from qsim.kinematics import rr_apply, rr_dot_apply, rt_entries
from qsim.control.layout import *  # noqa: F401,F403 - the named indices (C_*, S_*, N_*) the kernels use

__all__ = ["position_law", "integrate_position", "integrate_yaw", "attitude_law", "yaw_drag_demand", "allocate", "rotor_law", "step", "N_CONST", "SIZE",
           "N_COUNT"]



@kernel
def _clip(u, lo, hi):
    return lo if u < lo else hi if u > hi else u


@kernel
def position_law(c, px, py, pz, vx, vy, vz, phi, th, psi, xd, yd, zd, vxd, vyd, vzd, axd, ayd, azd):
    """Position loop: eq. (28) ν = ξ̈_d − f_ξ + (I₃ + A_ξ2A_ξ1) q_ξ1 + (A_ξ1 + A_ξ2) q̇_ξ1 (E10-E12), with
    −f_ξ − G = (1/m) R_t K_t R_tᵀ ξ̇ of eq. (16) for ``full``; then the lift f and the references Φ_d, Θ_d of
    eq. (33)-(35) with C_Φd in (35) (E14) and the current Ψ. f is clamped to at least C_FMIN (also when
    (33) is undefined), the asin arguments to ±sin(tilt limit).
    ``integral`` variant (integral backstepping, Bouabdallah & Siegwart, IROS 2007; docs/integral_backstepping.md): the
    proportional gain is I₃ + A_ξ2A_ξ1 + Λ (in C_KP) and ν gains A_ξ2 Λ χ, χ = ∫ q_ξ1 dt of
    :func:`integrate_position` (state S_INT).
    Returns (f, Φ_d, Θ_d, tilt_limited, lift_clamped)."""
    m, g = c[C_M], c[C_G]
    s_max, f_min = c[C_SMAX], c[C_FMIN]
    if math.isinf(phi) or math.isinf(th) or math.isinf(psi):
        raise ValueError("math domain error")  # what cos(±inf) raises
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(th), sin(th)
    cp, sp = cos(psi), sin(psi)
    nux = c[C_KP] * (xd - px) + c[C_KD] * (vxd - vx)
    nuy = c[C_KP + 1] * (yd - py) + c[C_KD + 1] * (vyd - vy)
    nuz = c[C_KP + 2] * (zd - pz) + c[C_KD + 2] * (vzd - vz) + g
    if c[C_FF] != 0.0:
        nux += axd
        nuy += ayd
        nuz += azd
    if c[C_INT] != 0.0:
        nux += c[C_KI] * c[S_INT]
        nuy += c[C_KI + 1] * c[S_INT + 1]
        nuz += c[C_KI + 2] * c[S_INT + 2]
    if c[C_FULL] != 0.0:
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rt_entries(cf, sf, ct, st, cp, sp)
        dx = c[C_KT] * (r00 * vx + r10 * vy + r20 * vz) / m
        dy = c[C_KT + 1] * (r01 * vx + r11 * vy + r21 * vz) / m
        dz = c[C_KT + 2] * (r02 * vx + r12 * vy + r22 * vz) / m
        nux += r00 * dx + r01 * dy + r02 * dz
        nuy += r10 * dx + r11 * dy + r12 * dz
        nuz += r20 * dx + r21 * dy + r22 * dz
    den = cf * ct
    f = m * nuz / den if den > like(den, 1e-9) else like(den, -1.0)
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
    phid = asin(s)
    s = (cp * ux + sp * uy) / cos(phid)
    if s > s_max:
        s, tilt_limited = s_max, True
    elif s < -s_max:
        s, tilt_limited = -s_max, True
    thd = asin(s)
    return f, phid, thd, tilt_limited, lift_clamped


@kernel
def integrate_position(w, limited, ex, ey, ez):
    """The integral variant's χ ← χ + Δt q_ξ1 (q_ξ1 = ξ_d − ξ: ``ex, ey, ez``), Δt the time since the position
    law's last run (rotor-loop samples counted in S_INT_N, times T_s), then |χ_i| ≤ C_XMAX (the bound on the
    integral's acceleration |a₂ λ χ|). Anti-windup (conditional integration): χ is held when ``limited`` (no
    previous run, or its Φ_d / Θ_d was clipped to the tilt limit or its lift clamped) or a motor voltage was
    clipped since that run (S_INT_SAT). Resets the counter and the flag. No-op for the other variants."""
    if w[C_INT] == 0.0:
        return
    dt = w[S_INT_N] / w[C_ITS]
    hold = limited or w[S_INT_SAT] != 0.0
    w[S_INT_N] = like(dt, 0.0)
    w[S_INT_SAT] = like(dt, 0.0)
    if not hold:
        w[S_INT] = _clip(w[S_INT] + dt * ex, -w[C_XMAX], w[C_XMAX])
        w[S_INT + 1] = _clip(w[S_INT + 1] + dt * ey, -w[C_XMAX + 1], w[C_XMAX + 1])
        w[S_INT + 2] = _clip(w[S_INT + 2] + dt * ez, -w[C_XMAX + 2], w[C_XMAX + 2])


@kernel
def integrate_yaw(w, first, e):
    """The integral variant's χ_Ψ ← χ_Ψ + Δt (Ψ_d − Ψ) (``e``), Δt since the attitude law's last run, clamped to
    C_XMAX+3; held at the ``first`` run and when a motor voltage was clipped since the last run."""
    if w[C_INT] == 0.0:
        return
    dt = w[S_INT_N + 1] / w[C_ITS]
    hold = first or w[S_INT_SAT + 1] != 0.0
    w[S_INT_N + 1] = like(dt, 0.0)
    w[S_INT_SAT + 1] = like(dt, 0.0)
    if not hold:
        w[S_INT + 3] = _clip(w[S_INT + 3] + dt * e, -w[C_XMAX + 3], w[C_XMAX + 3])


@kernel
def integral_tick(w, saturated):
    """After each rotor-loop sample (integral variant): count it for Δt, note a clipped voltage."""
    if w[C_INT] != 0.0:
        w[S_INT_N] += like(w[0], 1.0)
        w[S_INT_N + 1] += like(w[0], 1.0)
        if saturated:
            w[S_INT_SAT] = w[S_INT_SAT + 1] = like(w[0], 1.0)


@kernel
def attitude_law(c, phi, th, psi, dphi, dth, dpsi, o1, o2, o3, o4, phid, thd, psid, yaw_rate, yaw_acc):
    """Attitude loop, torques (T₁, T₂, T₃) [N m]. e = η̈_d + (I₃ + A_η2A_η1) q_η1 + (A_η1 + A_η2) q̇_η1 with
    η̇_d = η̈_d = 0 for roll and pitch (docs/equations.md §0.5) and the yaw error not wrapped. ``full``, eq. (38)
    with f_η of (17) (E2: the Ṙ_r η̇ term; E8: h enters (R_r η̇) × (I R_r η̇ + h)):
    T = I (R_r e + Ṙ_r η̇) + K_r ω + ω × (I ω + h), ω = R_r η̇. ``simplified``, eq. (39):
    T = I e + η̇ × (I η̇ + h). h = s_g I_r Σ s_i Ω_i e₃ (E6). ``integral`` variant: the yaw row of e gains
    a₂ λ_Ψ χ_Ψ (and λ_Ψ in C_KA), χ_Ψ = ∫(Ψ_d − Ψ) dt of :func:`integrate_yaw`."""
    Ix, Iy, Iz = c[C_I], c[C_I + 1], c[C_I + 2]
    e1 = c[C_KA] * (phid - phi) - c[C_KB] * dphi
    e2 = c[C_KA + 1] * (thd - th) - c[C_KB + 1] * dth
    e3 = c[C_KA + 2] * (psid - psi) + c[C_KB + 2] * (yaw_rate - dpsi)
    if c[C_FF] != 0.0:
        e3 += yaw_acc
    if c[C_INT] != 0.0:
        e3 += c[C_KI + 3] * c[S_INT + 3]
    hz = c[C_HIR] * (o1 - o2 + o3 - o4)
    if c[C_FULL] != 0.0:
        if math.isinf(phi) or math.isinf(th):
            raise ValueError("math domain error")
        cf, sf = cos(phi), sin(phi)
        ct, st = cos(th), sin(th)
        wx, wy, wz = rr_apply(cf, sf, ct, st, dphi, dth, dpsi)
        cx, cy, cz = rr_dot_apply(cf, sf, ct, st, dphi, dth, dphi, dth, dpsi)
        ex, ey, ez = rr_apply(cf, sf, ct, st, e1, e2, e3)
        Lx, Ly, Lz = Ix * wx, Iy * wy, Iz * wz + hz
        T1 = Ix * (ex + cx) + c[C_KR] * wx + (wy * Lz - wz * Ly)
        T2 = Iy * (ey + cy) + c[C_KR + 1] * wy + (wz * Lx - wx * Lz)
        T3 = Iz * (ez + cz) + c[C_KR + 2] * wz + (wx * Ly - wy * Lx)
    else:
        Lx, Ly, Lz = Ix * dphi, Iy * dth, Iz * dpsi + hz
        T1 = Ix * e1 + (dth * Lz - dpsi * Ly)
        T2 = Iy * e2 + (dpsi * Lx - dphi * Lz)
        T3 = Iz * e3 + (dphi * Ly - dth * Lx)
    return T1, T2, T3


@kernel
def yaw_drag_demand(c, T3, f, has_prev, p1, p2, p3, p4, iTs):
    """The yaw torque D [N m] the allocation (42) asks of the rotors' drag for the attitude law's T₃.

    The paper's law: D = T₃. The reaction-aware law (``C_REACT``; derivation in docs/equations.md §0.4 terms):
    over the next period the frame's yaw torque is the drag of the new Ω_d plus the motors' reaction to the
    rotor acceleration the rotor law (40) commands through its backward difference Ω̇_d,
    D + I_r Σ (−s_i)(Ω_d,i − Ω_d,i,prev)/T_s with s = (+1, −1, +1, −1). With
    Ω_d,i − Ω_d,i,prev ≈ (Ω²_d,i − Ω²_d,i,prev)/(2Ω̄) and Σ (−s_i) Ω²_d,i = D/d from (42) the balance
    D + c (D − D_prev)/T_s = T₃ holds with c = I_r/(2 d Ω̄), Ω̄ = √(f/4b) the mean rotor speed and
    D_prev = d Σ (−s_i) Ω²_d,i,prev the drag torque of the previous Ω_d; so D = (T₃ + β D_prev)/(1 + β),
    β = c/T_s. The paper's law leaves the reaction out, which makes the Ω̇_d feed-forward a delayed feedback
    of the frame's yaw acceleration; with the coherent d it diverges at 50 Hz (``qsim analyze point --params
    coherent``; the hand-derived oracle ``tests/oracles/yaw_channel.py``).
    Without a previous sample (Ω̇_d = 0, no reaction) D = T₃."""
    if c[C_REACT] == 0.0 or not has_prev:
        return T3
    Dp = c[C_D] * ((p2 * p2 + p4 * p4) - (p1 * p1 + p3 * p3))
    beta = c[C_IRH] * iTs / sqrt(f * c[C_I4B])
    return (T3 + beta * Dp) / (like(beta, 1.0) + beta)


@kernel
def allocate(c, T1, T2, T3, f):
    """Ω²_d (4) [rad²/s²] for torques T and lift f: eq. (42) corrected to the exact inverse of (8) (E15: the
    last column is (4b)⁻¹, not (4d)⁻¹). Not clipped."""
    i2lb, i4d, i4b = c[C_I2LB], c[C_I4D], c[C_I4B]
    fb = f * i4b
    return (fb - T2 * i2lb - T3 * i4d, fb - T1 * i2lb + T3 * i4d,
            fb + T2 * i2lb - T3 * i4d, fb + T1 * i2lb + T3 * i4d)


@kernel
def rotor_law(c, o1, o2, o3, o4, w1, w2, w3, w4, has_prev, p1, p2, p3, p4, iTs):
    """From the allocated Ω²_d (w1..w4): Ω_d = √max(Ω²_d, 0) and the rotor law eq. (40) solved for the voltage (E17):
    u = [Ω̇_d − f_m(Ω) + κ (Ω_d − Ω)] / k_u with the backward difference Ω̇_d = (Ω_d − Ω_d,prev) / T_s
    (0 without a previous sample), f_m(Ω) = −k_Ω0 − k_Ω1 Ω − k_Ω2 Ω²; then clipped to [u_min, u_max].
    ``iTs``: 1 / (the rotor loop's period). Returns (u (4), Ω_d (4), saturated (4))."""
    k0, k1, k2, iku = c[C_K0], c[C_K1], c[C_K2], c[C_IKU]
    u_min, u_max = c[C_UMIN], c[C_UMAX]
    zero = like(k0, 0.0)
    od1 = sqrt(w1) if w1 > 0.0 else zero
    od2 = sqrt(w2) if w2 > 0.0 else zero
    od3 = sqrt(w3) if w3 > 0.0 else zero
    od4 = sqrt(w4) if w4 > 0.0 else zero
    if has_prev:
        dd1, dd2, dd3, dd4 = (od1 - p1) * iTs, (od2 - p2) * iTs, (od3 - p3) * iTs, (od4 - p4) * iTs
    else:
        dd1 = dd2 = dd3 = dd4 = zero
    u1 = (dd1 + k0 + (k1 + k2 * o1) * o1 + c[C_KAP] * (od1 - o1)) * iku
    u2 = (dd2 + k0 + (k1 + k2 * o2) * o2 + c[C_KAP + 1] * (od2 - o2)) * iku
    u3 = (dd3 + k0 + (k1 + k2 * o3) * o3 + c[C_KAP + 2] * (od3 - o3)) * iku
    u4 = (dd4 + k0 + (k1 + k2 * o4) * o4 + c[C_KAP + 3] * (od4 - o4)) * iku
    s1 = not (u_min <= u1 and u1 <= u_max)
    s2 = not (u_min <= u2 and u2 <= u_max)
    s3 = not (u_min <= u3 and u3 <= u_max)
    s4 = not (u_min <= u4 and u4 <= u_max)
    if s1 or s2 or s3 or s4:
        u1, u2 = _clip(u1, u_min, u_max), _clip(u2, u_min, u_max)
        u3, u4 = _clip(u3, u_min, u_max), _clip(u4, u_min, u_max)
    return (u1, u2, u3, u4), (od1, od2, od3, od4), (s1, s2, s3, s4)


@kernel
def step(w, n, run_position, run_attitude, px, py, pz, vx, vy, vz, phi, th, psi, dphi, dth, dpsi,
         o1, o2, o3, o4, xd, yd, zd, vxd, vyd, vzd, axd, ayd, azd, ref_yaw, ref_yaw_rate, ref_yaw_acc):
    """One rotor-loop sample (:meth:`qsim.control.Backstepping.step`): the inputs in ``w``'s precision, the
    position law when ``run_position`` (or nothing is held), the attitude law when ``run_attitude`` (or nothing
    is held), the rotor law every call with Ω_d of the previous sample; updates the holds and counters.
    Returns (u (4), Ω_d (4), f, T (3), (Φ_d, Θ_d, Ψ_d), tilt_limited, lift_clamped, saturated (4))."""
    one, zero = like(w[0], 1.0), like(w[0], 0.0)
    px, py, pz, vx, vy, vz = like(one, px), like(one, py), like(one, pz), like(one, vx), like(one, vy), like(one, vz)
    phi, th, psi, dphi, dth, dpsi = (like(one, phi), like(one, th), like(one, psi), like(one, dphi),
                                     like(one, dth), like(one, dpsi))
    o1, o2, o3, o4 = like(one, o1), like(one, o2), like(one, o3), like(one, o4)
    if run_position or w[S_POS + 8] == 0.0:
        integrate_position(w, w[S_POS + 8] == 0.0 or w[S_POS + 6] != 0.0 or w[S_POS + 7] != 0.0,
                           like(one, xd) - px, like(one, yd) - py, like(one, zd) - pz)
        f, phid, thd, tilt, lift = position_law(
            w, px, py, pz, vx, vy, vz, phi, th, psi, like(one, xd), like(one, yd), like(one, zd),
            like(one, vxd), like(one, vyd), like(one, vzd), like(one, axd), like(one, ayd), like(one, azd))
        w[S_POS], w[S_POS + 1], w[S_POS + 2] = f, phid, thd
        w[S_POS + 3], w[S_POS + 4], w[S_POS + 5] = ref_yaw, ref_yaw_rate, ref_yaw_acc
        w[S_POS + 6] = one if tilt else zero
        w[S_POS + 7] = one if lift else zero
        w[S_POS + 8] = one
        if tilt:
            n[N_TILT] += 1.0
        if lift:
            n[N_LIFT] += 1.0
    f, phid, thd = w[S_POS], w[S_POS + 1], w[S_POS + 2]
    if run_attitude or w[S_T + 3] == 0.0:
        integrate_yaw(w, w[S_T + 3] == 0.0, w[S_POS + 3] - psi)
        T1, T2, T3 = attitude_law(w, phi, th, psi, dphi, dth, dpsi, o1, o2, o3, o4, phid, thd,
                                  w[S_POS + 3], w[S_POS + 4], w[S_POS + 5])
        w[S_T], w[S_T + 1], w[S_T + 2], w[S_T + 3] = T1, T2, T3, one
    T1, T2, T3 = w[S_T], w[S_T + 1], w[S_T + 2]
    D = yaw_drag_demand(w, T3, f, w[S_PREV + 4] != 0.0, w[S_PREV], w[S_PREV + 1], w[S_PREV + 2], w[S_PREV + 3],
                        w[C_ITS])
    w1, w2, w3, w4 = allocate(w, T1, T2, D, f)
    u, od, sat = rotor_law(w, o1, o2, o3, o4, w1, w2, w3, w4, w[S_PREV + 4] != 0.0,
                           w[S_PREV], w[S_PREV + 1], w[S_PREV + 2], w[S_PREV + 3], w[C_ITS])
    if sat[0] or sat[1] or sat[2] or sat[3]:
        n[N_SAT] += 1.0
        for i in range(4):
            if sat[i]:
                n[N_SAT_MOTOR + i] += 1.0
    w[S_PREV], w[S_PREV + 1], w[S_PREV + 2], w[S_PREV + 3], w[S_PREV + 4] = od[0], od[1], od[2], od[3], one
    integral_tick(w, sat[0] or sat[1] or sat[2] or sat[3])
    n[N_STEPS] += 1.0
    return u, od, f, (T1, T2, T3), (phid, thd, w[S_POS + 3]), w[S_POS + 6] != 0.0, w[S_POS + 7] != 0.0, sat


# the functions as defined here: Backstepping chains its methods in Python when one of these was replaced
STOCK = {f.__name__: f for f in (position_law, integrate_position, integrate_yaw, integral_tick, attitude_law, yaw_drag_demand, allocate, rotor_law, step)}
