"""The force and state code of :class:`~qsim.plant.mujoco_plant.MujocoPlant`, compiled (one source).

:func:`forces` writes the generalised forces and motor torques into MuJoCo's arrays in place, once per physics
step; :func:`state_vector` reads the plant state out of them. ``MujocoPlant(kernel="python")`` runs the same
two functions interpreted (``.py_func``). Oracles: ``tests/unit/test_mjcf.py`` (closed forms, the analytic
plant).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from qsim import _jit
from qsim._jit import kernel
from qsim.kinematics import rpy_of_quat, rr_inv_apply, unit_quat_rt_entries

__all__ = ["forces", "state_vector", "state_row", "hold4", "AVAILABLE", "register", "unregister"]


@kernel
def forces(qpos, qvel, u, c, qfrc, ctrl):
    """qfrc_applied (10,) and ctrl (4,) from qpos (11,), qvel (10,), held voltages u (4,) and the constants
    c = (b, d, l b, I_r, k_u, k_Ω0, k_Ω1, k_Ω2, K_t (3), K_r (3)): the plant's forces of eq. (6)-(8) and (10)
    (with the drag −K_t v_B of E4) and the motor model (docs/equations.md §0.3) as MuJoCo's generalised forces."""
    b, d, lb, Ir, ku, k0, k1, k2 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]
    ktx, kty, ktz, krx, kry, krz = c[8], c[9], c[10], c[11], c[12], c[13]
    vx, vy, vz, p, q, r = qvel[0], qvel[1], qvel[2], qvel[3], qvel[4], qvel[5]
    o1, o2, o3, o4 = qvel[6], qvel[7], qvel[8], qvel[9]
    # rotation K_H → K_E from the (normalised) quaternion (w, x, y, z)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = unit_quat_rt_entries(qpos[3], qpos[4], qpos[5], qpos[6])
    w1, w2, w3, w4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    # body drag F_a = −K_t v_B plus total thrust along z_B (in K_H)
    fx = -ktx * (r00 * vx + r10 * vy + r20 * vz)
    fy = -kty * (r01 * vx + r11 * vy + r21 * vz)
    fz = b * (w1 + w2 + w3 + w4) - ktz * (r02 * vx + r12 * vy + r22 * vz)
    dw1, dw2, dw3, dw4 = d * w1, d * w2, d * w3, d * w4
    # motor torque frame → rotor, docs/equations.md §0.3; k_Ω,0 cannot spin a stopped rotor backwards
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
    # force in K_E
    qfrc[0] = r00 * fx + r01 * fy + r02 * fz
    qfrc[1] = r10 * fx + r11 * fy + r12 * fz
    qfrc[2] = r20 * fx + r21 * fy + r22 * fz
    # thrust moments r_i × f_i e₃ (eq. (8) rows 1-2) and body friction, in K_H
    qfrc[3] = lb * (w4 - w2) - krx * p
    qfrc[4] = lb * (w3 - w1) - kry * q
    # propeller drag torques −s_i d Ω_i² e₃ act on the rotor bodies: this is their free-joint part ...
    qfrc[5] = dw2 + dw4 - dw1 - dw3 - krz * r
    # ... and their hinge part (s_i e₃ · (−s_i d Ω_i² e₃))
    qfrc[6] = -dw1
    qfrc[7] = -dw2
    qfrc[8] = -dw3
    qfrc[9] = -dw4
    ctrl[0] = t1
    ctrl[1] = t2
    ctrl[2] = t3
    ctrl[3] = t4


@kernel
def state_vector(qpos, qvel, sens, acc_adr, yaw_prev, out):
    """The plant state as one vector ``out`` (26,): ζ, ζ̇, (Φ, Θ, Ψ), ω_B, Ω (4), η̇, the accelerometer
    (sensordata[acc_adr:acc_adr + 3]), the quaternion (w, x, y, z); Ψ continuous from ``yaw_prev``.
    Returns the continuous Ψ."""
    w, x, y, z = qpos[3], qpos[4], qpos[5], qpos[6]
    phi, theta, psi = rpy_of_quat(w, x, y, z)
    # Ψ = ψ + 2πn with n the whole turns of Ψ_prev: one rounding, not Ψ_prev + wrap(ψ − Ψ_prev), whose result moved
    # by an ulp with the reference, so a second read of the same state (any caller looking at it) changed the run
    yaw = psi + 2.0 * math.pi * math.floor((yaw_prev - psi) / (2.0 * math.pi) + 0.5)
    p, q, r = qvel[3], qvel[4], qvel[5]
    out[0], out[1], out[2] = qpos[0], qpos[1], qpos[2]
    out[3], out[4], out[5] = qvel[0], qvel[1], qvel[2]
    out[6], out[7], out[8] = phi, theta, yaw
    out[9], out[10], out[11] = p, q, r
    out[12], out[13], out[14], out[15] = qvel[6], qvel[7], qvel[8], qvel[9]
    # η̇ = R_r⁻¹ ω (eq. (4) with E1)
    out[16], out[17], out[18] = rr_inv_apply(math.cos(phi), math.sin(phi), math.cos(theta), math.tan(theta), p, q, r)
    out[19], out[20], out[21] = sens[acc_adr], sens[acc_adr + 1], sens[acc_adr + 2]
    out[22], out[23], out[24], out[25] = w, x, y, z
    return yaw


@kernel
def state_row(qpos, qvel, sens, acc_adr, yaw_prev, out, t, block, r):
    """:func:`state_vector` into ``out``, and row ``r`` of ``block`` gets the state columns of a result row:
    ``block[r, 0:17]`` = t, ζ, ζ̇, (Φ, Θ, Ψ), ω_B, Ω (``out[0:16]``). Returns the continuous Ψ."""
    if r < 0 or r >= block.shape[0] or block.shape[1] < 17:
        raise IndexError("state_row: row or columns outside the block")
    yaw = state_vector(qpos, qvel, sens, acc_adr, yaw_prev, out)
    row = block[r]
    row[0] = t
    for i in range(16):
        row[1 + i] = out[i]
    return yaw


@kernel
def hold4(u, lo, hi, out):
    """``out`` (4,) = the four voltages ``u`` clipped to [lo, hi] as ``min(hi, max(lo, u_i))`` does it in Python
    (a NaN gives lo)."""
    for i in range(4):
        x = u[i] if u[i] > lo else lo
        out[i] = x if x < hi else hi


AVAILABLE = _jit.AVAILABLE


def forces_signature() -> tuple:
    """The argument types of :func:`forces` (for ``qsim._jit.entry``): six C-contiguous float64 vectors."""
    from numba import types

    return (types.float64[::1],) * 6


def hold4_signature() -> tuple:
    """The argument types of :func:`hold4` (for ``qsim._jit.entry``): four floats, the bounds, the output."""
    from numba import types

    return (types.UniTuple(types.float64, 4), types.float64, types.float64, types.float64[::1])


def state_row_signature() -> tuple:
    """The argument types of :func:`state_row` (for ``qsim._jit.entry``)."""
    from numba import types

    v = types.float64[::1]
    return (v, v, v, types.int64, types.float64, v, types.float64, types.float64[:, ::1], types.intp)


# --------------------------------------------------------------------------------------------------
# The force code inside MuJoCo's own step loop (``MujocoPlant(kernel="callback")``, the default).
#
# ``mj_step(model, data, nstep=n)`` runs n physics steps in C; MuJoCo calls the global control callback
# ``mjcb_control`` in every forward pass (after the velocity stage, before actuation), so a compiled
# callback that writes qfrc_applied and ctrl there gives exactly the loop ``forces(); mj_step()`` without a
# Python round trip per step. The callback is process-global, so it acts only on the (model, data) pairs
# registered here by a plant: a table of raw addresses (model, data, qpos, qvel, qfrc_applied, ctrl, the
# plant's held voltages u and its constants c) that the plant adds at construction and removes when it is
# garbage-collected. Any other MjData stepped in the process is left alone. The callback itself is
# ``qsim.plant._callback.control`` (it reads this table); ``qsim.plant.mujoco_plant.install_callback`` installs
# it only when no other is installed, and a plant checks before each step that it is still installed (otherwise
# it steps with the Python loop). This module never imports ``_callback``: the table is here, the cfunc there.

_ROWS = 256  # row 0: [number of rows in use]; rows 1..: one registered plant each
_REGISTRY = np.zeros((_ROWS, 8), dtype=np.int64)
_LOCK = threading.Lock()
_SYMBOL = "qsim_mjcb_control_registry"  # the registry's address, resolved by name when the callback is linked


def register(model, data, qpos, qvel, qfrc, ctrl, u, c) -> int | None:
    """Add a plant's arrays to the callback's table; returns its row (None when the table is full)."""
    for a, n in ((qpos, 11), (qvel, 10), (qfrc, 10), (ctrl, 4), (u, 4), (c, 14)):
        if a.dtype != np.float64 or a.shape != (n,) or not a.flags.c_contiguous:
            raise ValueError(f"register: expected a contiguous float64 array of {n}, got {a.dtype} {a.shape}")
    row = (int(model._address), int(data._address), qpos.ctypes.data, qvel.ctypes.data, qfrc.ctypes.data,
           ctrl.ctypes.data, u.ctypes.data, c.ctypes.data)
    with _LOCK:
        reg = _REGISTRY
        used = int(reg[0, 0])
        free = [i for i in range(1, used + 1) if reg[i, 1] == 0]
        i = free[0] if free else used + 1
        if i >= _ROWS:
            return None
        reg[i, 0] = row[0]
        reg[i, 2:] = row[2:]
        reg[i, 1] = row[1]  # the data address last: the row matches only once it is complete
        if i > used:
            reg[0, 0] = i
    return i


def unregister(row: int, data_address: int) -> None:
    """Remove a row (when its plant is collected); a no-op if the row was already reused."""
    with _LOCK:
        if _REGISTRY[row, 1] == data_address:
            _REGISTRY[row, 1] = 0
            _REGISTRY[row, 0] = 0
