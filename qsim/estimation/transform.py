"""Acceleration transform, eq. (57) with E20 (z up, G = (0, 0, +g)): the central block of Fig. 2.

    a_t = A_s a_s − β̂ × p_s − ω̂ × (ω̂ × p_s) − R_t(η̂)ᵀ G      [= a + A_s a_s,b + A_s a_s,n]

a_t is the CoG's inertial acceleration in K_H with gravity and the lever-arm terms removed; it still
carries the (rotated) accelerometer bias and noise, which EKF2 models. β̂ = ω̇ comes from differencing
ω̂ (the cascade does that). At rest and level a_t = 0.
"""

from __future__ import annotations

import numpy as np

from qsim.numerics import MATH64

__all__ = ["accel_transform"]


def accel_transform(a_s, w, beta, eta, As, p_s, g: float, M=MATH64):
    """a_t (3 floats, K_H) and R_t(η̂) (9 floats, row-major) from the accelerometer sample a_s (K_S) [m/s²],
    ω̂ and β̂ (K_H) [rad/s, rad/s²], η̂ [rad], A_s (9 floats, row-major), p_s (K_H) [m], g [m/s²]: the compiled
    ``_kernels.accel_transform`` (eq. (57)) and ``qsim.kinematics.rt_entries`` (eq. (1)), the fast path's own
    functions. ``M``: MATH32 keeps float32 inputs in float32."""
    from qsim.estimation import _kernels
    from qsim.kinematics import rt_entries

    f = np.float32 if M is not MATH64 else float
    phi, th, psi = (f(v) for v in eta)
    Rt = rt_entries(M.cos(phi), M.sin(phi), M.cos(th), M.sin(th), M.cos(psi), M.sin(psi))
    dt = np.float32 if M is not MATH64 else np.float64
    a_t = _kernels.accel_transform(np.asarray(As, dtype=dt).reshape(3, 3), np.asarray(p_s, dtype=dt), f(g),
                                   *(f(v) for v in a_s), *(f(v) for v in w), *(f(v) for v in beta),
                                   f(Rt[6]), f(Rt[7]), f(Rt[8]))
    return tuple(f(v) for v in a_t), tuple(f(v) for v in Rt)
