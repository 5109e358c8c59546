"""Attitude kinematics: R_t, R_r, R_r⁻¹, Ṙ_r (eq. (1)–(5)) and quaternion conversions.

Conventions (EQUATIONS.md §2.1): η = (Φ, Θ, Ψ) roll, pitch, yaw in Z-Y-X order;
R_t = R_z(Ψ) R_y(Θ) R_x(Φ) maps K_H (body) components to K_E (world) components.
Quaternions are MuJoCo's order **(w, x, y, z)** everywhere in qsim.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "R_t",
    "R_r",
    "R_r_inv",
    "R_r_dot",
    "quat_from_rpy",
    "rpy_from_quat",
    "rpy_from_R",
    "R_from_quat",
    "wrap_angle",
]


def R_t(rpy) -> np.ndarray:
    """Rotation K_H → K_E of eq. (1). ``rpy``: (Φ, Θ, Ψ) [rad]. Returns (3, 3)."""
    phi, theta, psi = rpy
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def R_r(rpy) -> np.ndarray:
    """Euler-rate matrix of eq. (3): ω_B = R_r η̇. Returns (3, 3)."""
    phi, theta = rpy[0], rpy[1]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


def R_r_inv(rpy) -> np.ndarray:
    """Inverse of R_r, eq. (4) corrected: entry (1,3) is C_Φ T_Θ, not S_Φ T_Θ (erratum E1)."""
    phi, theta = rpy[0], rpy[1]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def R_r_dot(rpy, rpy_rate) -> np.ndarray:
    """Ṙ_r = Φ̇ ∂R_r/∂Φ + Θ̇ ∂R_r/∂Θ (used in the corrected eq. (5), erratum E2)."""
    phi, theta = rpy[0], rpy[1]
    dphi, dtheta = rpy_rate[0], rpy_rate[1]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array(
        [
            [0.0, 0.0, -ct * dtheta],
            [0.0, -sf * dphi, cf * ct * dphi - sf * st * dtheta],
            [0.0, -cf * dphi, -sf * ct * dphi - cf * st * dtheta],
        ]
    )


def quat_from_rpy(rpy) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of R_t(rpy)."""
    phi, theta, psi = rpy
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def R_from_quat(q) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z); it need not be normalised."""
    w, x, y, z = q
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)],
        ]
    )


def rpy_from_quat(q) -> tuple[float, float, float]:
    """Z-Y-X angles (Φ, Θ, Ψ) [rad] of a quaternion (w, x, y, z); Ψ in (−π, π]."""
    w, x, y, z = q
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    r20 = s * (x * z - w * y)
    r21 = s * (y * z + w * x)
    r22 = 1 - s * (x * x + y * y)
    r10 = s * (x * y + w * z)
    r00 = 1 - s * (y * y + z * z)
    return (math.atan2(r21, r22), math.asin(max(-1.0, min(1.0, -r20))), math.atan2(r10, r00))


def rpy_from_R(R) -> tuple[float, float, float]:
    """Z-Y-X angles (Φ, Θ, Ψ) [rad] of a rotation matrix R_t."""
    return (
        math.atan2(R[2][1], R[2][2]),
        math.asin(max(-1.0, min(1.0, -R[2][0]))),
        math.atan2(R[1][0], R[0][0]),
    )


def wrap_angle(a: float) -> float:
    """Wrap an angle into (−π, π]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi
