"""Compiled (numba) sensor samples: the arithmetic of the IMU's, the tachometer's and the camera's ``measure`` in one
call each (``tachometer_sample``, ``vision_sample``: value + bias + σ · normal on a row of the sensor's noise block).

``imu_sample`` forms the six readings (noise-free value + bias + σ · normal, in that order of operations, as
the Python code it replaces did) and steps the bias random walks, on the sensor's arrays: the noise block
(rows of 13 normals), the biases and a scratch output. Without numba the same function runs as Python;
``tests/unit/test_sensors.py`` holds the two equal bit for bit.
"""

from __future__ import annotations

import math

from qsim.sensors.base import due as _due  # the schedule rule, in the sensors' light module

try:
    from numba import njit
except ImportError:  # pragma: no cover
    njit = None

__all__ = ["imu_sample", "due", "tachometer_sample", "vision_sample", "sample_signature", "warm", "AVAILABLE", "B_SG", "B_SA", "B_WG", "B_WA", "B_OUT", "NB"]

# the IMU's state vector: biases (gyro 3, accelerometer 3), σ_gyro, σ_accel, T σ_gyro-walk, T σ_accel-walk,
# the sample's six readings
B_SG, B_SA, B_WG, B_WA, B_OUT = 6, 7, 8, 9, 10
NB = 16


def _imu_sample(gyro, adr, accel, nz, i, b, drop_z, blocked):
    """Row i of the noise block nz: unless normal 12 is below ``drop_z`` (a dropout) or ``blocked`` (an
    outage), b[B_OUT:B_OUT+6] = gyro[adr:adr+3], accel (3) plus the biases plus σ times normals 0-5; then
    the biases step by T σ_walk times normals 6-11. Returns 0 without a sample, 1 for finite readings, 2
    when one is not finite."""
    code = 0
    if not (nz[i, 12] < drop_z or blocked):
        sg, sa = b[B_SG], b[B_SA]
        b[B_OUT] = gyro[adr] + b[0] + sg * nz[i, 0]
        b[B_OUT + 1] = gyro[adr + 1] + b[1] + sg * nz[i, 1]
        b[B_OUT + 2] = gyro[adr + 2] + b[2] + sg * nz[i, 2]
        b[B_OUT + 3] = accel[0] + b[3] + sa * nz[i, 3]
        b[B_OUT + 4] = accel[1] + b[4] + sa * nz[i, 4]
        b[B_OUT + 5] = accel[2] + b[5] + sa * nz[i, 5]
        code = 1
        for k in range(6):
            if not math.isfinite(b[B_OUT + k]):
                code = 2
    wg, wa = b[B_WG], b[B_WA]  # eq. (47) discrete: b_{k+1} = b_k + T w
    b[0] += wg * nz[i, 6]
    b[1] += wg * nz[i, 7]
    b[2] += wg * nz[i, 8]
    b[3] += wa * nz[i, 9]
    b[4] += wa * nz[i, 10]
    b[5] += wa * nz[i, 11]
    return code


def _tachometer_sample(nz, i, drop_z, blocked, o1, o2, o3, o4, c, out):
    """Row i of the noise block nz (rows of 5 normals): unless normal 4 is below ``drop_z`` (a dropout) or
    ``blocked`` (an outage), out[0:4] = Ω_i + b_i + σ_Ω n_i (``c`` = σ_Ω, b_1..b_4; that order of operations).
    Returns whether there is a sample."""
    if nz[i, 4] < drop_z or blocked:
        return False
    s = c[0]
    out[0] = o1 + c[1] + s * nz[i, 0]
    out[1] = o2 + c[2] + s * nz[i, 1]
    out[2] = o3 + c[3] + s * nz[i, 2]
    out[3] = o4 + c[4] + s * nz[i, 3]
    return True


def _vision_sample(nz, i, drop_z, blocked, x, y, z, r, p, yw, c, out):
    """Row i of the noise block nz (rows of 7 normals): unless normal 6 is below ``drop_z`` (a dropout) or
    ``blocked`` (an outage), out[0:6] = (ζ, η) + b + σ n (``c`` = σ_position, σ_attitude, the six biases; that
    order of operations). Returns whether there is a frame."""
    if nz[i, 6] < drop_z or blocked:
        return False
    sp, sa = c[0], c[1]
    out[0] = x + c[2] + sp * nz[i, 0]
    out[1] = y + c[3] + sp * nz[i, 1]
    out[2] = z + c[4] + sp * nz[i, 2]
    out[3] = r + c[5] + sa * nz[i, 3]
    out[4] = p + c[6] + sa * nz[i, 4]
    out[5] = yw + c[7] + sa * nz[i, 5]
    return True


if njit is not None:
    imu_sample = njit(cache=True, error_model="numpy")(_imu_sample)
    due = njit(cache=True, error_model="numpy")(_due)
    tachometer_sample = njit(cache=True, error_model="numpy")(_tachometer_sample)
    vision_sample = njit(cache=True, error_model="numpy")(_vision_sample)
else:  # pragma: no cover
    imu_sample, due, tachometer_sample, vision_sample = _imu_sample, _due, _tachometer_sample, _vision_sample


def sample_signature(values: int) -> tuple:
    """The argument types of :func:`tachometer_sample` (``values`` 4) or :func:`vision_sample` (6)."""
    from numba import types

    f, v = types.float64, types.float64[::1]
    return (types.float64[:, ::1], types.intp, f, types.boolean) + (f,) * values + (v, v)
AVAILABLE = njit is not None

_WARM = []


def warm() -> None:
    """Compile (or load from numba's cache) once per process, on scratch arrays, before a timed run."""
    if _WARM:
        return
    import numpy as np

    imu_sample(np.zeros(3), 0, np.zeros(3), np.zeros((1, 13)), 0, np.zeros(NB), -1.0, False)
    _WARM.append(True)
