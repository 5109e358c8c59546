"""Compiled per-physics-step force code for :class:`~qsim.plant.mujoco_plant.MujocoPlant` (numba).

The scalar-Python ``MujocoPlant._apply_forces`` is the reference; :func:`forces` computes the same
generalised forces and motor torques from MuJoCo's arrays in place, in about 0.3 µs per call instead of
~3 µs (the closed loop calls it 11 times per control period). ``tests/unit/test_mjcf.py`` holds the two
equal. Without numba, ``forces`` is None and the plant uses the Python version.
"""

from __future__ import annotations

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a dependency; keep the plant usable without it
    njit = None

__all__ = ["forces", "AVAILABLE"]


def _forces(qpos, qvel, u, c, qfrc, ctrl):
    """qfrc_applied (10,) and ctrl (4,) from qpos (11,), qvel (10,), held voltages u (4,) and the
    constants c = (b, d, l b, I_r, k_u, k_Ω0, k_Ω1, k_Ω2, K_t (3), K_r (3)). Same equations, same order
    of operations as ``MujocoPlant._apply_forces``."""
    b, d, lb, Ir, ku, k0, k1, k2 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]
    ktx, kty, ktz, krx, kry, krz = c[8], c[9], c[10], c[11], c[12], c[13]
    vx, vy, vz, p, q, r = qvel[0], qvel[1], qvel[2], qvel[3], qvel[4], qvel[5]
    o1, o2, o3, o4 = qvel[6], qvel[7], qvel[8], qvel[9]
    qw, qx, qy, qz = qpos[3], qpos[4], qpos[5], qpos[6]
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    w1, w2, w3, w4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    fx = -ktx * (r00 * vx + r10 * vy + r20 * vz)
    fy = -kty * (r01 * vx + r11 * vy + r21 * vz)
    fz = b * (w1 + w2 + w3 + w4) - ktz * (r02 * vx + r12 * vy + r22 * vz)
    dw1, dw2, dw3, dw4 = d * w1, d * w2, d * w3, d * w4
    t1 = Ir * (ku * u[0] - k0 - k1 * o1 - k2 * w1) + dw1
    t2 = Ir * (ku * u[1] - k0 - k1 * o2 - k2 * w2) + dw2
    t3 = Ir * (ku * u[2] - k0 - k1 * o3 - k2 * w3) + dw3
    t4 = Ir * (ku * u[3] - k0 - k1 * o4 - k2 * w4) + dw4
    if o1 <= 0.0 and t1 < dw1:
        t1 = dw1
    if o2 <= 0.0 and t2 < dw2:
        t2 = dw2
    if o3 <= 0.0 and t3 < dw3:
        t3 = dw3
    if o4 <= 0.0 and t4 < dw4:
        t4 = dw4
    qfrc[0] = r00 * fx + r01 * fy + r02 * fz
    qfrc[1] = r10 * fx + r11 * fy + r12 * fz
    qfrc[2] = r20 * fx + r21 * fy + r22 * fz
    qfrc[3] = lb * (w4 - w2) - krx * p
    qfrc[4] = lb * (w3 - w1) - kry * q
    qfrc[5] = dw2 + dw4 - dw1 - dw3 - krz * r
    qfrc[6] = -dw1
    qfrc[7] = -dw2
    qfrc[8] = -dw3
    qfrc[9] = -dw4
    ctrl[0] = t1
    ctrl[1] = t2
    ctrl[2] = t3
    ctrl[3] = t4


# error_model="numpy": no ZeroDivision checks; fastmath off: IEEE semantics, the same rounding as Python
forces = njit(cache=True, error_model="numpy")(_forces) if njit is not None else None
AVAILABLE = forces is not None
