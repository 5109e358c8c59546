"""Acceleration transform, eq. (57) with E20 (z up, G = (0, 0, +g)): the central block of Fig. 2.

    a_t = A_s a_s − β̂ × p_s − ω̂ × (ω̂ × p_s) − R_t(η̂)ᵀ G      [= a + A_s a_s,b + A_s a_s,n]

a_t is the CoG's inertial acceleration in K_H with gravity and the lever-arm terms removed; it still
carries the (rotated) accelerometer bias and noise, which EKF2 models. β̂ = ω̇ comes from differencing
ω̂ (the cascade does that). At rest and level a_t = 0.
"""

from __future__ import annotations

from qsim.numerics import MATH64

__all__ = ["accel_transform"]


def accel_transform(a_s, w, beta, eta, As, p_s, g: float, M=MATH64):
    """a_t (3 floats, K_H) and R_t(η̂) (9 floats, row-major) from the accelerometer sample a_s (K_S) [m/s²],
    ω̂ and β̂ (K_H) [rad/s, rad/s²], η̂ [rad], A_s (9 floats, row-major), p_s (K_H) [m], g [m/s²].
    ``M``: the math namespace (MATH32 keeps float32 inputs in float32)."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = As
    ax, ay, az = a_s
    wx, wy, wz = w
    bx, by, bz = beta
    px, py, pz = p_s
    # ω × p_s, then ω × (ω × p_s), and β × p_s
    cx, cy, cz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
    ccx, ccy, ccz = wy * cz - wz * cy, wz * cx - wx * cz, wx * cy - wy * cx
    bpx, bpy, bpz = by * pz - bz * py, bz * px - bx * pz, bx * py - by * px
    phi, th, psi = eta
    sf, cf = M.sin(phi), M.cos(phi)
    st, ct = M.sin(th), M.cos(th)
    sp, cp = M.sin(psi), M.cos(psi)
    # R_t (eq. (1)); its last row times g is R_tᵀ G
    r20, r21, r22 = -st, sf * ct, cf * ct
    a_t = (a00 * ax + a01 * ay + a02 * az - bpx - ccx - g * r20,
           a10 * ax + a11 * ay + a12 * az - bpy - ccy - g * r21,
           a20 * ax + a21 * ay + a22 * az - bpz - ccz - g * r22)
    Rt = (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
          ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
          r20, r21, r22)
    return a_t, Rt
