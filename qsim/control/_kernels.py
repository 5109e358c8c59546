"""Compiled (numba) hot paths of a control period in float64: the reference filter, the controller, both in one.

* ``step`` — :meth:`qsim.control.Backstepping.step`: the position law (28), (33)-(35), the attitude law
  (38)/(39), the corrected allocation (42) and the rotor law (40), with the multi-rate holds, Ω_d of the
  previous sample and the counters kept in one float64 array ``w`` (layout below). The same expressions in
  the same order as the Python methods ``position_law``, ``attitude_law``, ``allocate`` and ``rotor_law``
  of ``backstepping.py``, which stay the reference.
* ``filter_outputs``, ``filter_step``, ``filter_reference_step`` — :class:`qsim.guidance.ReferenceFilter`
  with 4 channels: state (4, N), constants ``c = (p_W, p_W², A_d row-major (N × N), B_d (N))``; the same
  arithmetic as its Python methods (row sums of x ← A_d x + B_d r from left to right over the lower
  triangle, the derivative outputs as written in ``ReferenceFilter.outputs``).
* ``fused`` — filter outputs, filter step and controller step of one sample, writing the sample's row
  (:func:`qsim.control.fused.make_fused_step`).

All compiled without fastmath (and no FMA contraction), so the IEEE results equal the Python references
to the last bit; ``tests/unit/test_control_kernel.py`` holds them so. They share this one file because
numba's cache checks only the file of the function it compiled, not the files of the functions it calls.

Inputs are scalars (a Python float unboxes in ~10 ns; a tuple, a list or a small array costs more).
Each kernel is called through the entry point of its one signature (``compiled``): compiled or loaded from
the cache once per process, at construction of its user, and called without the dispatcher's type
resolution (≈ 0.4 µs less per call; Python floats, ints and numpy scalars unbox as float64).
"""

from __future__ import annotations

import math

try:
    from numba import njit, types
except ImportError:  # pragma: no cover
    njit = None

__all__ = ["AVAILABLE", "compiled", "N_CONST", "S_POS", "S_T", "S_PREV", "S_CNT", "SIZE", "ROW_WIDTH"]

# w[0:N_CONST]: constants, in the order of Backstepping's _cp (13), _ca (13), _cr (11), _mix (3), then
# full, acc_feedforward and the reaction-aware yaw allocation as 1.0 / 0.0, then _cy (2): I_r/(2d), d.
N_CONST = 45
S_POS = 45  # held position-loop output: f, Φ_d, Θ_d, Ψ_d, Ψ̇_d, Ψ̈_d, tilt_limited, lift_clamped, valid
S_T = 54  # held torques T₁, T₂, T₃, valid
S_PREV = 58  # Ω_d of the previous sample (4), valid
S_CNT = 63  # steps, tilt_limited_count, lift_clamped_count, saturated_samples, saturated_count (4)
SIZE = 71


def _step(w, run_position, run_attitude,
          px, py, pz, vx, vy, vz, phi, th, psi, dphi, dth, dpsi, o1, o2, o3, o4,
          xd, yd, zd, vxd, vyd, vzd, axd, ayd, azd, ref_yaw, ref_yaw_rate, ref_yaw_acc):
    full = w[40] != 0.0
    ff = w[41] != 0.0
    trig = False  # cos/sin of Φ and Θ computed by the position law in this call (the attitude law reuses them)
    cf = sf = ct = st = 0.0

    # -- position law, eq. (28), (33)-(35) (Backstepping.position_law)
    if run_position or w[S_POS + 8] == 0.0:
        m, g = w[0], w[1]
        ktx, kty, ktz = w[2], w[3], w[4]
        kpx, kpy, kpz = w[5], w[6], w[7]
        kdx, kdy, kdz = w[8], w[9], w[10]
        s_max, f_min = w[11], w[12]
        if math.isinf(phi) or math.isinf(th) or math.isinf(psi):
            raise ValueError("math domain error")  # what math.cos(±inf) raises in the Python law
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(th), math.sin(th)
        cp, sp = math.cos(psi), math.sin(psi)
        trig = True
        nux = kpx * (xd - px) + kdx * (vxd - vx)
        nuy = kpy * (yd - py) + kdy * (vyd - vy)
        nuz = kpz * (zd - pz) + kdz * (vzd - vz) + g
        if ff:
            nux += axd
            nuy += ayd
            nuz += azd
        if full:
            r00, r01, r02 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
            r10, r11, r12 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
            r20, r21, r22 = -st, sf * ct, cf * ct
            dx = ktx * (r00 * vx + r10 * vy + r20 * vz) / m
            dy = kty * (r01 * vx + r11 * vy + r21 * vz) / m
            dz = ktz * (r02 * vx + r12 * vy + r22 * vz) / m
            nux += r00 * dx + r01 * dy + r02 * dz
            nuy += r10 * dx + r11 * dy + r12 * dz
            nuz += r20 * dx + r21 * dy + r22 * dz
        den = cf * ct
        f = m * nuz / den if den > 1e-9 else -1.0
        lift_clamped = not f >= f_min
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
        phid = math.asin(s)
        s = (cp * ux + sp * uy) / math.cos(phid)
        if s > s_max:
            s, tilt_limited = s_max, True
        elif s < -s_max:
            s, tilt_limited = -s_max, True
        thd = math.asin(s)
        w[S_POS], w[S_POS + 1], w[S_POS + 2] = f, phid, thd
        w[S_POS + 3], w[S_POS + 4], w[S_POS + 5] = ref_yaw, ref_yaw_rate, ref_yaw_acc
        w[S_POS + 6] = 1.0 if tilt_limited else 0.0
        w[S_POS + 7] = 1.0 if lift_clamped else 0.0
        w[S_POS + 8] = 1.0
        if tilt_limited:
            w[S_CNT + 1] += 1.0
        if lift_clamped:
            w[S_CNT + 2] += 1.0
    f, phid, thd = w[S_POS], w[S_POS + 1], w[S_POS + 2]
    psid, yaw_rate, yaw_acc = w[S_POS + 3], w[S_POS + 4], w[S_POS + 5]

    # -- attitude law, eq. (38) / (39) (Backstepping.attitude_law), on the (held) position outputs
    if run_attitude or w[S_T + 3] == 0.0:
        Ix, Iy, Iz = w[13], w[14], w[15]
        krx, kry, krz = w[16], w[17], w[18]
        hIr = w[19]
        ka1, ka2, ka3 = w[20], w[21], w[22]
        kb1, kb2, kb3 = w[23], w[24], w[25]
        e1 = ka1 * (phid - phi) - kb1 * dphi
        e2 = ka2 * (thd - th) - kb2 * dth
        e3 = ka3 * (psid - psi) + kb3 * (yaw_rate - dpsi)
        if ff:
            e3 += yaw_acc
        hz = hIr * (o1 - o2 + o3 - o4)
        if full:
            if not trig:
                if math.isinf(phi) or math.isinf(th):
                    raise ValueError("math domain error")
                cf, sf = math.cos(phi), math.sin(phi)
                ct, st = math.cos(th), math.sin(th)
            wx = dphi - st * dpsi
            wy = cf * dth + sf * ct * dpsi
            wz = -sf * dth + cf * ct * dpsi
            cx = -ct * dth * dpsi
            cy = -sf * dphi * dth + (cf * ct * dphi - sf * st * dth) * dpsi
            cz = -cf * dphi * dth + (-sf * ct * dphi - cf * st * dth) * dpsi
            Lx, Ly, Lz = Ix * wx, Iy * wy, Iz * wz + hz
            T1 = Ix * (e1 - st * e3 + cx) + krx * wx + (wy * Lz - wz * Ly)
            T2 = Iy * (cf * e2 + sf * ct * e3 + cy) + kry * wy + (wz * Lx - wx * Lz)
            T3 = Iz * (-sf * e2 + cf * ct * e3 + cz) + krz * wz + (wx * Ly - wy * Lx)
        else:
            Lx, Ly, Lz = Ix * dphi, Iy * dth, Iz * dpsi + hz
            T1 = Ix * e1 + (dth * Lz - dpsi * Ly)
            T2 = Iy * e2 + (dpsi * Lx - dphi * Lz)
            T3 = Iz * e3 + (dphi * Ly - dth * Lx)
        w[S_T], w[S_T + 1], w[S_T + 2], w[S_T + 3] = T1, T2, T3, 1.0
    T1, T2, T3 = w[S_T], w[S_T + 1], w[S_T + 2]

    # -- allocation (42) corrected (Backstepping.allocate) and rotor law (40) (Backstepping.rotor_law)
    k0, k1, k2, iku = w[26], w[27], w[28], w[29]
    kap1, kap2, kap3, kap4 = w[30], w[31], w[32], w[33]
    iTs, u_min, u_max = w[34], w[35], w[36]
    i2lb, i4d, i4b = w[37], w[38], w[39]
    D = T3
    if w[42] != 0.0 and w[S_PREV + 4] != 0.0:  # reaction-aware yaw allocation (Backstepping.rotor_law)
        irh, dcoef = w[43], w[44]
        p1, p2, p3, p4 = w[S_PREV], w[S_PREV + 1], w[S_PREV + 2], w[S_PREV + 3]
        Dp = dcoef * ((p2 * p2 + p4 * p4) - (p1 * p1 + p3 * p3))
        beta = irh * iTs / math.sqrt(f * i4b)
        D = (T3 + beta * Dp) / (1.0 + beta)
    fb = f * i4b
    w1 = fb - T2 * i2lb - D * i4d
    w2 = fb - T1 * i2lb + D * i4d
    w3 = fb + T2 * i2lb - D * i4d
    w4 = fb + T1 * i2lb + D * i4d
    od1 = math.sqrt(w1) if w1 > 0.0 else 0.0
    od2 = math.sqrt(w2) if w2 > 0.0 else 0.0
    od3 = math.sqrt(w3) if w3 > 0.0 else 0.0
    od4 = math.sqrt(w4) if w4 > 0.0 else 0.0
    if w[S_PREV + 4] == 0.0:
        dd1 = dd2 = dd3 = dd4 = 0.0
    else:
        dd1 = (od1 - w[S_PREV]) * iTs
        dd2 = (od2 - w[S_PREV + 1]) * iTs
        dd3 = (od3 - w[S_PREV + 2]) * iTs
        dd4 = (od4 - w[S_PREV + 3]) * iTs
    u1 = (dd1 + k0 + (k1 + k2 * o1) * o1 + kap1 * (od1 - o1)) * iku
    u2 = (dd2 + k0 + (k1 + k2 * o2) * o2 + kap2 * (od2 - o2)) * iku
    u3 = (dd3 + k0 + (k1 + k2 * o3) * o3 + kap3 * (od3 - o3)) * iku
    u4 = (dd4 + k0 + (k1 + k2 * o4) * o4 + kap4 * (od4 - o4)) * iku
    s1 = not (u_min <= u1 and u1 <= u_max)
    s2 = not (u_min <= u2 and u2 <= u_max)
    s3 = not (u_min <= u3 and u3 <= u_max)
    s4 = not (u_min <= u4 and u4 <= u_max)
    if s1 or s2 or s3 or s4:
        u1 = u_min if u1 < u_min else u_max if u1 > u_max else u1
        u2 = u_min if u2 < u_min else u_max if u2 > u_max else u2
        u3 = u_min if u3 < u_min else u_max if u3 > u_max else u3
        u4 = u_min if u4 < u_min else u_max if u4 > u_max else u4
        w[S_CNT + 3] += 1.0
        if s1:
            w[S_CNT + 4] += 1.0
        if s2:
            w[S_CNT + 5] += 1.0
        if s3:
            w[S_CNT + 6] += 1.0
        if s4:
            w[S_CNT + 7] += 1.0
    w[S_PREV], w[S_PREV + 1], w[S_PREV + 2], w[S_PREV + 3], w[S_PREV + 4] = od1, od2, od3, od4, 1.0
    w[S_CNT] += 1.0
    return ((u1, u2, u3, u4), (od1, od2, od3, od4), f, (T1, T2, T3), (phid, thd, psid),
            w[S_POS + 6] != 0.0, w[S_POS + 7] != 0.0, (s1, s2, s3, s4))


# --- reference filter, 4 channels


def _filter_advance(x, c, r0, r1, r2, r3):
    """x ← A_d x + B_d r for the 4 channels, in place."""
    N = x.shape[1]
    b0 = 2 + N * N
    for ch in range(4):
        rc = r0 if ch == 0 else r1 if ch == 1 else r2 if ch == 2 else r3
        for i in range(N - 1, -1, -1):  # row i reads x[ch, :i+1], which rows above i have not written yet
            a0 = 2 + i * N
            acc = c[a0] * x[ch, 0]
            for j in range(1, i + 1):
                acc = acc + c[a0 + j] * x[ch, j]
            x[ch, i] = acc + c[b0 + i] * rc


def _filter_outputs(x, c):
    """(y, ẏ, ÿ), one 4-tuple each, of the current state."""
    n = x.shape[1] - 1
    p, p2 = c[0], c[1]
    y0, y1, y2, y3 = x[0, n], x[1, n], x[2, n], x[3, n]
    d0 = p * (x[0, n - 1] - x[0, n])
    d1 = p * (x[1, n - 1] - x[1, n])
    d2 = p * (x[2, n - 1] - x[2, n])
    d3 = p * (x[3, n - 1] - x[3, n])
    a0 = p2 * (x[0, n - 2] - 2.0 * x[0, n - 1] + x[0, n])
    a1 = p2 * (x[1, n - 2] - 2.0 * x[1, n - 1] + x[1, n])
    a2 = p2 * (x[2, n - 2] - 2.0 * x[2, n - 1] + x[2, n])
    a3 = p2 * (x[3, n - 2] - 2.0 * x[3, n - 1] + x[3, n])
    return (y0, y1, y2, y3), (d0, d1, d2, d3), (a0, a1, a2, a3)


def _filter_step(x, c, r0, r1, r2, r3):
    filter_advance(x, c, r0, r1, r2, r3)


def _filter_reference_step(x, c, r0, r1, r2, r3):
    """The outputs of the current state in the order of :class:`qsim.control.Reference` (ξ_d, ξ̇_d, ξ̈_d as
    3-tuples, then Ψ_d, Ψ̇_d, Ψ̈_d), then advance the state with the target r."""
    y, yd, ydd = filter_outputs(x, c)
    filter_advance(x, c, r0, r1, r2, r3)
    return (y[0], y[1], y[2]), (yd[0], yd[1], yd[2]), (ydd[0], ydd[1], ydd[2]), y[3], yd[3], ydd[3]


# --- filter and controller of one sample, writing its row

# columns written: ref position (3), velocity (3), acceleration (3), yaw (1), target (4), u_volts (4),
# omega_d (4), lift (1), torques (3), rpy_d (3), saturated (1)
ROW_WIDTH = 30


def _fused(w, fx, fc, block, k, col, run_position, run_attitude,
           px, py, pz, vx, vy, vz, phi, th, psi, dphi, dth, dpsi, o1, o2, o3, o4, r0, r1, r2, r3):
    """Reference from the filter's outputs, filter step with r, controller step; row k of ``block`` gets
    the ROW_WIDTH columns from ``col``. Returns (u_volts, Ω_d)."""
    if k < 0 or k >= block.shape[0] or col < 0 or col + ROW_WIDTH > block.shape[1]:
        raise IndexError("fused: row or columns outside the block")
    y, yd, ydd = filter_outputs(fx, fc)
    filter_advance(fx, fc, r0, r1, r2, r3)
    u, od, f, T, rpy_d, _, _, sat = step(
        w, run_position, run_attitude, px, py, pz, vx, vy, vz, phi, th, psi, dphi, dth, dpsi, o1, o2, o3, o4,
        y[0], y[1], y[2], yd[0], yd[1], yd[2], ydd[0], ydd[1], ydd[2], y[3], yd[3], ydd[3])
    row = block[k]
    row[col], row[col + 1], row[col + 2] = y[0], y[1], y[2]
    row[col + 3], row[col + 4], row[col + 5] = yd[0], yd[1], yd[2]
    row[col + 6], row[col + 7], row[col + 8] = ydd[0], ydd[1], ydd[2]
    row[col + 9] = y[3]
    row[col + 10], row[col + 11], row[col + 12], row[col + 13] = r0, r1, r2, r3
    row[col + 14], row[col + 15], row[col + 16], row[col + 17] = u[0], u[1], u[2], u[3]
    row[col + 18], row[col + 19], row[col + 20], row[col + 21] = od[0], od[1], od[2], od[3]
    row[col + 22] = f
    row[col + 23], row[col + 24], row[col + 25] = T[0], T[1], T[2]
    row[col + 26], row[col + 27], row[col + 28] = rpy_d[0], rpy_d[1], rpy_d[2]
    row[col + 29] = 1.0 if sat[0] or sat[1] or sat[2] or sat[3] else 0.0
    return u, od


AVAILABLE = njit is not None
if AVAILABLE:
    _jit = njit(cache=True, error_model="numpy")
    step = _jit(_step)
    filter_advance = _jit(_filter_advance)
    filter_outputs = _jit(_filter_outputs)
    filter_step = _jit(_filter_step)
    filter_reference_step = _jit(_filter_reference_step)
    fused = _jit(_fused)
    _F8, _ARR, _MAT = types.float64, types.float64[::1], types.float64[:, ::1]
    _SIGNATURES = {
        "step": (_ARR, types.boolean, types.boolean) + (_F8,) * 28,
        "filter_outputs": (_MAT, _ARR),
        "filter_step": (_MAT, _ARR) + (_F8,) * 4,
        "filter_reference_step": (_MAT, _ARR) + (_F8,) * 4,
        "fused": (_ARR, _MAT, _ARR, _MAT, types.intp, types.intp, types.boolean, types.boolean) + (_F8,) * 20,
    }
_ENTRIES: dict = {}


def compiled(name: str):
    """The entry point of kernel ``name`` for its one signature, compiled or loaded from numba's cache once
    per process."""
    entry = _ENTRIES.get(name)
    if entry is None:
        entry = _ENTRIES[name] = globals()[name].compile(_SIGNATURES[name])
    return entry
