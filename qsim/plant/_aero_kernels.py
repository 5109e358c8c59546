"""Compiled functions of the aerodynamic effects beyond eq. (10) (the models: ``qsim.plant.aero``).

:func:`aero_forces` is the one source of the wind / rotor-drag / axial-inflow / ground-effect forces: the
MuJoCo plant calls it every physics step when an effect is on (after eq. (10)'s forces from
``_kernels.forces``, it adds the difference), and the cross-check evaluates the same function.
"""

from __future__ import annotations

import math

from qsim._jit import kernel
from qsim.kinematics import unit_quat_rt_entries

__all__ = ["aero_forces", "shaping_filter", "AERO_CONSTANTS", "DIAG_WIDTH"]

# layout of the constants array ``a``
AERO_CONSTANTS = ("k_d", "k_z", "ground_effect", "rotor_radius", "l", "Ktx", "Kty", "Ktz", "b", "k_h")
# layout of ``diag``: wind (K_E, 3), airspeed ‖ζ̇ − w‖, drag force (body + rotor drag, K_E, 3),
# thrust change Σ ΔT_i (axial inflow and ground effect) [N]
DIAG_WIDTH = 8


@kernel
def shaping_filter(Ad, Ld, C, x, noise, out):
    """x ← A_d x + L_d n_k, out[k] = C x (the exactly sampled Dryden filter), over a block of samples."""
    x0, x1 = x[0], x[1]
    for k in range(out.shape[0]):
        n0, n1 = noise[k, 0], noise[k, 1]
        y0 = Ad[0, 0] * x0 + Ad[0, 1] * x1 + Ld[0, 0] * n0 + Ld[0, 1] * n1
        y1 = Ad[1, 0] * x0 + Ad[1, 1] * x1 + Ld[1, 0] * n0 + Ld[1, 1] * n1
        x0, x1 = y0, y1
        out[k] = C[0] * x0 + C[1] * x1
    x[0], x[1] = x0, x1


@kernel
def ground_ratio(z, R):
    """Cheeseman–Bennett T/T_∞ = 1/(1 − (R/4z)²), hub height z clamped at R/2 (ratio at most 4/3)."""
    ze = max(z, 0.5 * R)
    q = R / (4.0 * ze)
    return 1.0 / (1.0 - q * q)


@kernel
def aero_forces(qpos, qvel, a, w, qfrc, diag):
    """Add to qfrc (free-joint generalised force: K_E force at the CoG, K_H moment) what the aerodynamic
    options change against eq. (10)'s forces already in it, for the state (qpos, qvel) and wind w (K_E):

    * body drag on the air-relative velocity: −K_t R_tᵀ(ζ̇ − w) instead of −K_t R_tᵀ ζ̇;
    * per rotor i at r_i (K_H), air-relative v_i = R_tᵀ(ζ̇ − w) + ω × r_i: in-plane drag
      −k_d Ω_i (v_i,x, v_i,y, 0) and thrust T_i = g_i (b Ω_i² − k_z Ω_i v_i,z + k_h (v_i,x² + v_i,y²)) (the last
      term: translational lift, 0 unless ``aero.translational_lift``), g_i the ground-effect ratio
      at the hub's height above z_E = 0 (1 when off); the change T_i − b Ω_i² acts along z_B at r_i.
    Writes the diagnostics (see DIAG_WIDTH)."""
    kd, kz, ge, Rr, l = a[0], a[1], a[2], a[3], a[4]
    ktx, kty, ktz, b = a[5], a[6], a[7], a[8]
    kh = a[9]
    # R_t (K_H → K_E) of the plant's unit quaternion (w, x, y, z)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = unit_quat_rt_entries(qpos[3], qpos[4], qpos[5], qpos[6])
    wx, wy, wz = w[0], w[1], w[2]
    ax, ay, az = qvel[0] - wx, qvel[1] - wy, qvel[2] - wz  # air-relative velocity, K_E
    # in K_H
    bx = r00 * ax + r10 * ay + r20 * az
    by = r01 * ax + r11 * ay + r21 * az
    bz = r02 * ax + r12 * ay + r22 * az
    # body drag on the air-relative velocity minus the −K_t R_tᵀ ζ̇ already applied: +K_t R_tᵀ w
    wbx = r00 * wx + r10 * wy + r20 * wz
    wby = r01 * wx + r11 * wy + r21 * wz
    wbz = r02 * wx + r12 * wy + r22 * wz
    dbx, dby, dbz = ktx * wbx, kty * wby, ktz * wbz  # change of the body drag (K_H)
    fx, fy, fz = dbx, dby, dbz
    mx, my, mz = 0.0, 0.0, 0.0
    hx, hy = 0.0, 0.0  # rotor drag sum (K_H)
    dT = 0.0
    p, q, r = qvel[3], qvel[4], qvel[5]
    for i in range(4):
        # rotor positions (+ layout): 1 (+l, 0), 2 (0, −l), 3 (−l, 0), 4 (0, +l)
        if i == 0:
            px, py = l, 0.0
        elif i == 1:
            px, py = 0.0, -l
        elif i == 2:
            px, py = -l, 0.0
        else:
            px, py = 0.0, l
        om = qvel[6 + i]
        vx = bx - r * py  # ω × r_i with r_i = (px, py, 0): (−r py, r px, p py − q px)
        vy = by + r * px
        vz = bz + p * py - q * px
        Hx = -kd * om * vx
        Hy = -kd * om * vy
        T0 = b * om * om
        T = T0 - kz * om * vz
        if kh != 0.0:
            T += kh * (vx * vx + vy * vy)
        if ge != 0.0:
            zi = qpos[2] + r20 * px + r21 * py  # hub height above the floor z_E = 0
            T = T * ground_ratio(zi, Rr)
        d = T - T0
        fx += Hx
        fy += Hy
        fz += d
        hx += Hx
        hy += Hy
        dT += d
        # r_i × (Hx, Hy, d)
        mx += py * d
        my += -px * d
        mz += px * Hy - py * Hx
    qfrc[0] += r00 * fx + r01 * fy + r02 * fz
    qfrc[1] += r10 * fx + r11 * fy + r12 * fz
    qfrc[2] += r20 * fx + r21 * fy + r22 * fz
    qfrc[3] += mx
    qfrc[4] += my
    qfrc[5] += mz
    diag[0], diag[1], diag[2] = wx, wy, wz
    diag[3] = math.sqrt(ax * ax + ay * ay + az * az)
    # total drag force (body drag on the air-relative velocity + rotor drag), K_E
    gx, gy, gz = -ktx * bx + hx, -kty * by + hy, -ktz * bz
    diag[4] = r00 * gx + r01 * gy + r02 * gz
    diag[5] = r10 * gx + r11 * gy + r12 * gz
    diag[6] = r20 * gx + r21 * gy + r22 * gz
    diag[7] = dT


from qsim.plant._kernels import forces as _forces  # noqa: E402  (eq. (10)'s forces, compiled)


@kernel
def forces_with_aero(qpos, qvel, u, c, a, w, qfrc, ctrl, diag):
    """One physics step's forces with the aerodynamic options: eq. (10)'s (``_kernels.forces``), then
    :func:`aero_forces` on top (one compiled call per step)."""
    _forces(qpos, qvel, u, c, qfrc, ctrl)
    aero_forces(qpos, qvel, a, w, qfrc, diag)


def forces_with_aero_py(qpos, qvel, u, c, a, w, qfrc, ctrl, diag):
    """:func:`forces_with_aero` interpreted (the plant's ``kernel="python"`` and ``NUMBA_DISABLE_JIT=1``)."""
    getattr(_forces, "py_func", _forces)(qpos, qvel, u, c, qfrc, ctrl)
    getattr(aero_forces, "py_func", aero_forces)(qpos, qvel, a, w, qfrc, diag)


def signature():
    """The argument types of :func:`forces_with_aero` (for ``qsim._jit.entry``)."""
    from numba import types

    v = types.float64[::1]
    return (v,) * 9
