"""Attitude kinematics, one function per relation: R_t (eq. (1)), R_r (eq. (3)), R_r⁻¹ (eq. (4), corrected by
E1), Ṙ_r η̇ (eq. (5), E2), quaternion ↔ Z-Y-X angles, angle wrapping.

Used by the plants, the controller, the estimator and the sensors. The scalar functions are compiled
(:func:`qsim._jit.kernel`) and inlined into the compiled blocks that call them; with ``NUMBA_DISABLE_JIT=1``
they run as Python. They take the sines and cosines their caller already has, so a block computes each
trigonometric value once; they are dtype-generic (float64 or float32 in, the same type out). The matrix
forms (:func:`R_t`, :func:`R_r`, :func:`R_r_inv`, :func:`R_r_dot`) are numpy arrays built from the same
scalar functions, for set-up code and tests; :func:`R_t_batch` is R_t for many attitudes at once (reductions
over a series), the same expressions of :func:`rt_entries` evaluated on arrays.

Angles are wrapped one way everywhere (:func:`wrap`; :func:`wrap_angle` for floats and arrays): into
[−π, π) as (a + π) mod 2π − π, the modulo being the floor modulo (Python's and numba's ``%``, ``np.mod``).

Conventions (docs/equations.md §2.1): η = (Φ, Θ, Ψ) roll, pitch, yaw in Z-Y-X order;
R_t = R_z(Ψ) R_y(Θ) R_x(Φ) maps K_H (body) components to K_E (world) components.
Quaternions are MuJoCo's order **(w, x, y, z)** everywhere in qsim.
"""

from __future__ import annotations

import math

import numpy as np

from qsim._jit import kernel, like

__all__ = [
    "rt_entries", "rr_apply", "rr_inv_apply", "rr_dot_apply", "unit_quat_rt_entries", "rpy_of_quat", "wrap",
    "R_t", "R_t_batch", "R_r", "R_r_inv", "R_r_dot", "quat_from_rpy", "rpy_from_quat", "rpy_from_R", "R_from_quat",
    "wrap_angle",
]

_TWO_PI = 2.0 * math.pi


# ---------------------------------------------------------------------------------------------- compiled

@kernel
def rt_entries(cf, sf, ct, st, cp, sp):
    """R_t of eq. (1), row-major (r00, r01, …, r22), from cos/sin of Φ, Θ, Ψ."""
    return (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
            ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
            -st, sf * ct, cf * ct)


@kernel
def rr_apply(cf, sf, ct, st, a, b, c):
    """R_r v for v = (a, b, c), eq. (3) (ω_B = R_r η̇), from cos/sin of Φ and Θ."""
    return (a - st * c, cf * b + sf * ct * c, -sf * b + cf * ct * c)


@kernel
def rr_inv_apply(cf, sf, ct, tt, p, q, r):
    """R_r⁻¹ ω for ω = (p, q, r), eq. (4) corrected: entry (1,3) is C_Φ T_Θ, not S_Φ T_Θ (E1). ``tt`` is
    T_Θ; callers pass tan(Θ) or S_Θ/C_Θ as their block always has (the two differ in the last bit)."""
    return (p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct)


@kernel
def rr_dot_apply(cf, sf, ct, st, dphi, dth, a, b, c):
    """Ṙ_r v for v = (a, b, c), Ṙ_r = Φ̇ ∂R_r/∂Φ + Θ̇ ∂R_r/∂Θ (the term the printed eq. (5) drops, E2);
    with v = η̇ it is the Ṙ_r η̇ of the corrected eq. (5) and (17)."""
    return (-ct * dth * c,
            -sf * dphi * b + (cf * ct * dphi - sf * st * dth) * c,
            -cf * dphi * b + (-sf * ct * dphi - cf * st * dth) * c)


@kernel
def unit_quat_rt_entries(qw, qx, qy, qz):
    """R_t row-major of a unit quaternion (w, x, y, z) (the MuJoCo plant's own, normalised, attitude)."""
    return (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy),
            2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx),
            2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))


@kernel
def rpy_of_quat(w, x, y, z):
    """Z-Y-X angles (Φ, Θ, Ψ) [rad] of a quaternion (w, x, y, z), not necessarily normalised; Ψ in (−π, π]."""
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    r20 = s * (x * z - w * y)
    r21 = s * (y * z + w * x)
    r22 = 1 - s * (x * x + y * y)
    r10 = s * (x * y + w * z)
    r00 = 1 - s * (y * y + z * z)
    return math.atan2(r21, r22), math.asin(max(-1.0, min(1.0, -r20))), math.atan2(r10, r00)


@kernel
def wrap(a):
    """An angle ``a`` [rad] wrapped into [−π, π): (a + π) mod 2π − π [rad].

    ``mod`` is the floor modulo (Python's and numba's ``%``, numpy's ``np.mod``): the exact fmod remainder,
    moved into [0, 2π), so the only roundings are those of a + π and of the final − π. The one wrapping of qsim
    (the plant's continuous yaw, the yaw innovation of the EKFs and their gate, the yaw errors of the metrics
    and NEES). In ``a``'s precision: a float32 stays float32 (π and 2π are rounded to float32 first).
    Interpreted (``wrap.py_func``, or NUMBA_DISABLE_JIT=1) the same expression wraps a numpy array
    elementwise: :func:`wrap_angle`."""
    pi = like(a, math.pi)
    return (a + pi) % like(a, _TWO_PI) - pi


# ------------------------------------------------------------------------------- matrices (set-up, tests)

def _trig(rpy):
    phi, theta, psi = (float(v) for v in rpy)
    return math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)


def _columns(apply, *args) -> np.ndarray:
    """The matrix whose columns are ``apply`` of the unit vectors (C-contiguous, as numpy's products expect)."""
    cols = [apply(*args, *e) for e in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))]
    return np.array([[cols[j][i] for j in range(3)] for i in range(3)])


def R_t(rpy) -> np.ndarray:
    """Rotation K_H → K_E of eq. (1). ``rpy``: (Φ, Θ, Ψ) [rad]. Returns (3, 3)."""
    return np.array(rt_entries(*_trig(rpy))).reshape(3, 3)


def R_t_batch(rpy) -> np.ndarray:
    """R_t of eq. (1) for each attitude of ``rpy`` (..., 3) [rad] (rows (Φ, Θ, Ψ), e.g. a series (n, 3)) →
    (..., 3, 3): :func:`rt_entries`'s expressions on arrays of np.cos/np.sin, so each matrix equals
    ``R_t(rpy[i])`` to rounding (np.cos and math.cos may differ in the last bit)."""
    rpy = np.asarray(rpy, dtype=float)
    if rpy.ndim == 0 or rpy.shape[-1] != 3:
        raise ValueError(f"R_t_batch: expected attitudes of shape (..., 3), got shape {rpy.shape}")
    phi, theta, psi = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    entries = getattr(rt_entries, "py_func", rt_entries)(np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta),
                                                        np.cos(psi), np.sin(psi))
    return np.stack(entries, axis=-1).reshape(rpy.shape[:-1] + (3, 3))


def R_r(rpy) -> np.ndarray:
    """Euler-rate matrix of eq. (3): ω_B = R_r η̇. Returns (3, 3)."""
    return _columns(rr_apply, *_trig(rpy)[:4])


def R_r_inv(rpy) -> np.ndarray:
    """Inverse of R_r, eq. (4) corrected (E1). Returns (3, 3)."""
    cf, sf, ct, _, _, _ = _trig(rpy)
    return _columns(rr_inv_apply, cf, sf, ct, math.tan(float(rpy[1])))


def R_r_dot(rpy, rpy_rate) -> np.ndarray:
    """Ṙ_r = Φ̇ ∂R_r/∂Φ + Θ̇ ∂R_r/∂Θ (E2). Returns (3, 3)."""
    cf, sf, ct, st, _, _ = _trig(rpy)
    return _columns(rr_dot_apply, cf, sf, ct, st, float(rpy_rate[0]), float(rpy_rate[1]))


def quat_from_rpy(rpy) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of R_t(rpy)."""
    phi, theta, psi = rpy
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def R_from_quat(q) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z); it need not be normalised."""
    w, x, y, z = q
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    return np.array([[1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
                     [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
                     [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)]])


def rpy_from_quat(q) -> tuple[float, float, float]:
    """Z-Y-X angles (Φ, Θ, Ψ) [rad] of a quaternion (w, x, y, z); Ψ in (−π, π]."""
    w, x, y, z = (float(v) for v in q)
    return tuple(float(v) for v in rpy_of_quat(w, x, y, z))


def rpy_from_R(R) -> tuple[float, float, float]:
    """Z-Y-X angles (Φ, Θ, Ψ) [rad] of a rotation matrix R_t."""
    return (math.atan2(R[2][1], R[2][2]), math.asin(max(-1.0, min(1.0, -R[2][0]))), math.atan2(R[1][0], R[0][0]))


def wrap_angle(a):
    """:func:`wrap` for Python code: ``a`` [rad] into [−π, π) as (a + π) mod 2π − π. A number gives a float;
    an array (any shape; float32 stays float32, integers become float64) gives an array, elementwise. The same
    expression as the compiled :func:`wrap` (run as Python), so the two agree bit for bit."""
    f = getattr(wrap, "py_func", wrap)
    if np.ndim(a) == 0:
        return float(f(float(a)))
    a = np.asarray(a)
    return f(a if a.dtype.kind == "f" else a.astype(float))
