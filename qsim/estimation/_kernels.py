"""Compiled (numba) hot path of the cascade: one IMU step of both filters and one vision update.

The same equations as ``attitude.py`` (EKF1, eq. (49)-(50)), ``transform.py`` (eq. (57)) and ``position.py``
(EKF2 with the attitude coupling), written as loops over small arrays; ``CascadeEstimator`` uses them for
``impl="fast"`` in float64 when numba is installed. The structured Python filters and the filterpy
reference stay: ``tests/unit/test_estimation.py`` holds all three equal to 1e-12.

The cascade calls them on one flat state vector (layout below) so that a call passes few arguments (numba
unboxes each, ~0.1 µs an array): ``imu_step`` (a prediction, and the replay history's copy of the state),
``fuse`` (a vision update and its diagnostics), ``outputs`` (the controller's estimates) and ``record``
(the outputs and the simulation's row of records in the same call). Each has its Python code beside it
(``_imu_step`` …), tested equal bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover
    njit = None

__all__ = ["AVAILABLE", "propagate", "update", "imu_step", "fuse", "outputs", "record", "NX", "NC", "NS", "NOUT"]

# The cascade's fast path keeps both filters in one flat float64 vector X, so that a snapshot (the replay
# history) is one copy and a kernel call passes one array: x1 (6), P1 (6×6), x2 (9), P2 (9×9), ω̂ of the
# previous IMU sample (3) and whether there is one (1.0/0.0).
X_X1, X_P1, X_X2, X_P2, X_WP, X_HP = 0, 6, 42, 51, 132, 135
NX = 136
# constants C: A_s (3×3, row-major), p_s (3), c of _propagate (7), R of EKF1 and EKF2 (per axis)
C_AS, C_PS, C_C, C_R1, C_R2 = 0, 9, 12, 19, 20
NC = 21
# scratch S: F1 (6×6), F2 (9×9), W (9×9), ω̂ out (3), K (up to 9×3), A (up to 9×9), then the last vision
# update's diagnostics D: ν1 (3), ν2 (3), S1 (3×3), S2 (3×3), NIS1, NIS2
S_F1, S_F2, S_W, S_WO, S_K, S_A, S_D = 0, 36, 117, 198, 201, 228, 309
NS = 335
# outputs: ζ̂ (3), R_t(η̂) v̂ (3), η̂ (3), R_r⁻¹(η̂) ω̂ (3), ω̂ (3)
NOUT = 15
_TWO_PI = 2.0 * math.pi


def _sandwich(F, P, W, n):
    """P ← F P Fᵀ (n × n), W is scratch."""
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += F[i, k] * P[k, j]
            W[i, j] = s
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += W[i, k] * F[j, k]
            P[i, j] = s


def _all_finite(A, n):
    for i in range(n):
        for j in range(n):
            if not math.isfinite(A[i, j]):
                return False
    return True


def _sandwich_ekf2(F, P, W):
    """:func:`_sandwich` for EKF2's F (9 × 9: rows 0-2 non-zero in columns 0-5, rows 3-5 only on the
    diagonal, rows 6-8 in columns 0-2 and on the diagonal), skipping the structural zeros; bit for bit
    ``_sandwich(F, P, W, 9)``. Each entry is the same sum, from +0 over ascending k, less terms that are
    ±0 when the other factor is finite, and adding ±0 never changes such a sum (in round-to-nearest it is
    never −0, and x ± 0 = x otherwise). A non-finite factor (0·inf = NaN) falls back to every term."""
    if not _all_finite(P, 9):
        _sandwich(F, P, W, 9)
        return
    for j in range(9):  # W = F P
        for i in range(3):
            s = 0.0
            for k in range(6):
                s += F[i, k] * P[k, j]
            W[i, j] = s
        for i in range(3, 6):
            W[i, j] = 0.0 + F[i, i] * P[i, j]
        for i in range(6, 9):
            s = 0.0
            for k in range(3):
                s += F[i, k] * P[k, j]
            W[i, j] = s + F[i, i] * P[i, j]
    if not _all_finite(W, 9):
        for i in range(9):
            for j in range(9):
                s = 0.0
                for k in range(9):
                    s += W[i, k] * F[j, k]
                P[i, j] = s
        return
    for i in range(9):  # P = W Fᵀ
        for j in range(3):
            s = 0.0
            for k in range(6):
                s += W[i, k] * F[j, k]
            P[i, j] = s
        for j in range(3, 6):
            P[i, j] = 0.0 + W[i, j] * F[j, j]
        for j in range(6, 9):
            s = 0.0
            for k in range(3):
                s += W[i, k] * F[j, k]
            P[i, j] = s + W[i, j] * F[j, j]


def _propagate(x1, P1, x2, P2, g, a, w_prev, has_prev, T, T_prev, As, ps, c, F1, F2, W, w_out):
    """Predict both filters over T with the inputs of the previous IMU sample (gyro g, accelerometer a, K_S)
    and EKF1's posterior at that sample. c = (grav, σ_ω, σ_ω,b, σ_a, σ_a,b, σ_v, τ (≤ 0: no coupling)).
    Writes ω̂ into w_out; updates x1 (6), P1 (6, 6), x2 (9), P2 (9, 9) in place."""
    grav, qg, qb, qa, qab, qp, tau = c[0], c[1], c[2], c[3], c[4], c[5], c[6]
    phi, th, psi = x1[0], x1[1], x1[2]
    d0, d1, d2 = g[0] - x1[3], g[1] - x1[4], g[2] - x1[5]
    p = As[0, 0] * d0 + As[0, 1] * d1 + As[0, 2] * d2  # ω̂ = A_s (ω_m − b̂)
    q = As[1, 0] * d0 + As[1, 1] * d1 + As[1, 2] * d2
    r = As[2, 0] * d0 + As[2, 1] * d1 + As[2, 2] * d2
    w_out[0], w_out[1], w_out[2] = p, q, r
    if has_prev:
        iT = 1.0 / T_prev
        bx, by, bz = (p - w_prev[0]) * iT, (q - w_prev[1]) * iT, (r - w_prev[2]) * iT
    else:
        bx = by = bz = 0.0
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(th), math.cos(th)
    sp, cp = math.sin(psi), math.cos(psi)
    # transform (57): a_t = A_s a_s − β̂ × p_s − ω̂ × (ω̂ × p_s) − R_tᵀ G
    px, py, pz = ps[0], ps[1], ps[2]
    cx, cy, cz = q * pz - r * py, r * px - p * pz, p * py - q * px
    ccx, ccy, ccz = q * cz - r * cy, r * cx - p * cz, p * cy - q * cx
    bpx, bpy, bpz = by * pz - bz * py, bz * px - bx * pz, bx * py - by * px
    r20, r21, r22 = -st, sf * ct, cf * ct
    at0 = As[0, 0] * a[0] + As[0, 1] * a[1] + As[0, 2] * a[2] - bpx - ccx - grav * r20
    at1 = As[1, 0] * a[0] + As[1, 1] * a[1] + As[1, 2] * a[2] - bpy - ccy - grav * r21
    at2 = As[2, 0] * a[0] + As[2, 1] * a[1] + As[2, 2] * a[2] - bpz - ccz - grav * r22
    r00, r01, r02 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
    r10, r11, r12 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
    # EKF2 process noise: T² σ_a I (+ κ T² J_g Σ_η J_gᵀ with EKF1's posterior Σ_η)
    T2 = T * T
    e00 = e01 = e02 = e11 = e12 = e22 = 0.0
    if tau > 0.0:
        rho = math.exp(-T / tau)
        kc = (1.0 + rho) / (1.0 - rho) * T2
        p00, p01, p11 = P1[0, 0], P1[0, 1], P1[1, 1]
        j01 = -grav * ct
        j10, j11 = grav * ct * cf, -grav * st * sf
        j20, j21 = -grav * ct * sf, -grav * st * cf
        u00, u01 = j01 * p01, j01 * p11
        u10, u11 = j10 * p00 + j11 * p01, j10 * p01 + j11 * p11
        u20, u21 = j20 * p00 + j21 * p01, j20 * p01 + j21 * p11
        e00 = kc * u01 * j01
        e01 = kc * (u00 * j10 + u01 * j11)
        e02 = kc * (u00 * j20 + u01 * j21)
        e11 = kc * (u10 * j10 + u11 * j11)
        e12 = kc * (u10 * j20 + u11 * j21)
        e22 = kc * (u20 * j20 + u21 * j21)
    # ---- EKF1 (49)-(50)
    tt = st / ct
    ict = 1.0 / ct
    m01, m02, m21, m22 = sf * tt, cf * tt, sf * ict, cf * ict
    A = cf * q - sf * r
    B = sf * q + cf * r
    for i in range(6):
        for j in range(6):
            F1[i, j] = 1.0 if i == j else 0.0
    F1[0, 0] = 1.0 + T * A * tt
    F1[0, 1] = T * B * ict * ict
    F1[1, 0] = -T * B
    F1[2, 0] = T * A * ict
    F1[2, 1] = T * B * st * ict * ict
    for j in range(3):  # −T R_r⁻¹ A_s
        F1[0, 3 + j] = -T * (As[0, j] + m01 * As[1, j] + m02 * As[2, j])
        F1[1, 3 + j] = -T * (cf * As[1, j] - sf * As[2, j])
        F1[2, 3 + j] = -T * (m21 * As[1, j] + m22 * As[2, j])
    _sandwich(F1, P1, W, 6)
    t2g = T2 * qg
    P1[0, 0] += t2g * (1.0 + tt * tt)
    P1[1, 1] += t2g
    P1[2, 2] += t2g * ict * ict
    P1[0, 2] += t2g * tt * ict
    P1[2, 0] += t2g * tt * ict
    for i in range(3, 6):
        P1[i, i] += T2 * qb
    x1[0] = phi + T * (p + m01 * q + m02 * r)
    x1[1] = th + T * A
    x1[2] = psi + T * B * ict
    # ---- EKF2
    v0, v1, v2, b0, b1, b2 = x2[0], x2[1], x2[2], x2[3], x2[4], x2[5]
    for i in range(9):
        for j in range(9):
            F2[i, j] = 1.0 if i == j else 0.0
    F2[0, 1], F2[0, 2] = T * r, -T * q
    F2[1, 0], F2[1, 2] = -T * r, T * p
    F2[2, 0], F2[2, 1] = T * q, -T * p
    for i in range(3):
        for j in range(3):
            F2[i, 3 + j] = -T * As[i, j]
    F2[6, 0], F2[6, 1], F2[6, 2] = T * r00, T * r01, T * r02
    F2[7, 0], F2[7, 1], F2[7, 2] = T * r10, T * r11, T * r12
    F2[8, 0], F2[8, 1], F2[8, 2] = T * r20, T * r21, T * r22
    _sandwich_ekf2(F2, P2, W)
    P2[0, 0] += T2 * qa + e00
    P2[1, 1] += T2 * qa + e11
    P2[2, 2] += T2 * qa + e22
    P2[0, 1] += e01
    P2[1, 0] += e01
    P2[0, 2] += e02
    P2[2, 0] += e02
    P2[1, 2] += e12
    P2[2, 1] += e12
    for i in range(3, 6):
        P2[i, i] += T2 * qab
    for i in range(6, 9):
        P2[i, i] += T2 * qp
    x2[0] = v0 - T * (q * v2 - r * v1) - T * (As[0, 0] * b0 + As[0, 1] * b1 + As[0, 2] * b2) + T * at0
    x2[1] = v1 - T * (r * v0 - p * v2) - T * (As[1, 0] * b0 + As[1, 1] * b1 + As[1, 2] * b2) + T * at1
    x2[2] = v2 - T * (p * v1 - q * v0) - T * (As[2, 0] * b0 + As[2, 1] * b1 + As[2, 2] * b2) + T * at2
    x2[6] += T * (r00 * v0 + r01 * v1 + r02 * v2)
    x2[7] += T * (r10 * v0 + r11 * v1 + r12 * v2)
    x2[8] += T * (r20 * v0 + r21 * v1 + r22 * v2)


def _update(P, x, i0, nu, r, S_out, K, A):
    """Joseph-form update for a measurement of x[i0:i0+3] with R = r I (as ``attitude.block_update``).
    Updates x and P in place, writes S into S_out, returns the NIS."""
    n = P.shape[0]
    a, b, c = P[i0, i0] + r, P[i0, i0 + 1], P[i0, i0 + 2]
    d, e, f = P[i0 + 1, i0 + 1] + r, P[i0 + 1, i0 + 2], P[i0 + 2, i0 + 2] + r
    S_out[0, 0], S_out[0, 1], S_out[0, 2] = a, b, c
    S_out[1, 0], S_out[1, 1], S_out[1, 2] = b, d, e
    S_out[2, 0], S_out[2, 1], S_out[2, 2] = c, e, f
    A_, B_, C_ = d * f - e * e, c * e - b * f, b * e - c * d
    idet = 1.0 / (a * A_ + b * B_ + c * C_)
    D_, E_, F_ = a * f - c * c, b * c - a * e, a * d - b * b
    n0, n1, n2 = nu[0], nu[1], nu[2]
    nis = (A_ * n0 * n0 + D_ * n1 * n1 + F_ * n2 * n2 + 2.0 * (B_ * n0 * n1 + C_ * n0 * n2 + E_ * n1 * n2)) * idet
    s00, s01, s02 = A_ * idet, B_ * idet, C_ * idet
    s11, s12, s22 = D_ * idet, E_ * idet, F_ * idet
    for i in range(n):
        p0, p1, p2 = P[i, i0], P[i, i0 + 1], P[i, i0 + 2]
        K[i, 0] = p0 * s00 + p1 * s01 + p2 * s02
        K[i, 1] = p0 * s01 + p1 * s11 + p2 * s12
        K[i, 2] = p0 * s02 + p1 * s12 + p2 * s22
    for i in range(n):
        x[i] += K[i, 0] * n0 + K[i, 1] * n1 + K[i, 2] * n2
    for i in range(n):  # A = (I − K C) P
        for j in range(n):
            A[i, j] = P[i, j] - (K[i, 0] * P[i0, j] + K[i, 1] * P[i0 + 1, j] + K[i, 2] * P[i0 + 2, j])
    for i in range(n):  # P = A − (A Cᵀ − r K) Kᵀ
        g0, g1, g2 = A[i, i0] - r * K[i, 0], A[i, i0 + 1] - r * K[i, 1], A[i, i0 + 2] - r * K[i, 2]
        for j in range(n):
            P[i, j] = A[i, j] - (g0 * K[j, 0] + g1 * K[j, 1] + g2 * K[j, 2])
    return nis


def _wrap_pi(a):
    """``qsim.numerics.wrap_pi``: angle in (−π, π] (fmod is exact, so numpy's equals math's)."""
    a = np.fmod(a + math.pi, _TWO_PI)
    if a <= 0.0:
        a += _TWO_PI
    return a - math.pi


def _imu_step(X, C, S, v, T, T_prev, R, slot):
    """``_propagate`` on the flat state X (layout above) with the previous IMU sample v (gyro, accelerometer:
    6 values); ω̂ of that sample becomes X's previous ω̂. With ``slot`` ≥ 0 the new state is copied to row
    ``slot`` of R (the replay history)."""
    wp = X[X_WP:X_WP + 3]
    w_out = S[S_WO:S_WO + 3]
    g = (v[0], v[1], v[2])
    a = (v[3], v[4], v[5])
    propagate(X[X_X1:X_X1 + 6], X[X_P1:X_P1 + 36].reshape((6, 6)), X[X_X2:X_X2 + 9],
              X[X_P2:X_P2 + 81].reshape((9, 9)), g, a, wp, X[X_HP] != 0.0, T, T_prev,
              C[C_AS:C_AS + 9].reshape((3, 3)), C[C_PS:C_PS + 3], C[C_C:C_C + 7],
              S[S_F1:S_F1 + 36].reshape((6, 6)), S[S_F2:S_F2 + 81].reshape((9, 9)),
              S[S_W:S_W + 81].reshape((9, 9)), w_out)
    wp[0], wp[1], wp[2] = w_out[0], w_out[1], w_out[2]
    X[X_HP] = 1.0
    if slot >= 0:
        for i in range(NX):
            R[slot, i] = X[i]


def _fuse(X, C, S, position, rpy):
    """One vision sample on the flat state: EKF1 with the attitude (yaw innovation wrapped), EKF2 with the
    position, both innovations formed before either update; ν, S and NIS go to S's diagnostics."""
    x1, x2 = X[X_X1:X_X1 + 6], X[X_X2:X_X2 + 9]
    D = S[S_D:S_D + 26]
    nu1, nu2 = D[0:3], D[3:6]
    nu1[0] = rpy[0] - x1[0]
    nu1[1] = rpy[1] - x1[1]
    nu1[2] = wrap_pi(rpy[2] - x1[2])
    nu2[0] = position[0] - x2[6]
    nu2[1] = position[1] - x2[7]
    nu2[2] = position[2] - x2[8]
    D[24] = update(X[X_P1:X_P1 + 36].reshape((6, 6)), x1, 0, nu1, C[C_R1], D[6:15].reshape((3, 3)),
                   S[S_K:S_K + 18].reshape((6, 3)), S[S_A:S_A + 36].reshape((6, 6)))
    D[25] = update(X[X_P2:X_P2 + 81].reshape((9, 9)), x2, 6, nu2, C[C_R2], D[15:24].reshape((3, 3)),
                   S[S_K:S_K + 27].reshape((9, 3)), S[S_A:S_A + 81].reshape((9, 9)))


def _outputs(X, C, g, has_g, OUT):
    """The controller's estimates at the newest IMU time into OUT (layout above), as
    ``CascadeEstimator.outputs``: ω̂ = A_s (ω_m − b̂) with the newest gyro sample g[0:3] (zero before any)."""
    phi, th, psi, b0, b1, b2 = X[0], X[1], X[2], X[3], X[4], X[5]
    if has_g:
        d0, d1, d2 = g[0] - b0, g[1] - b1, g[2] - b2
        p = C[0] * d0 + C[1] * d1 + C[2] * d2
        q = C[3] * d0 + C[4] * d1 + C[5] * d2
        r = C[6] * d0 + C[7] * d1 + C[8] * d2
    else:
        p = q = r = b0 * 0.0
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(th)
    tt = math.tan(th)
    OUT[9] = p + sf * tt * q + cf * tt * r
    OUT[10] = cf * q - sf * r
    OUT[11] = (sf * q + cf * r) / ct
    v0, v1, v2 = X[X_X2], X[X_X2 + 1], X[X_X2 + 2]
    st, cp, sp = math.sin(th), math.cos(psi), math.sin(psi)
    OUT[3] = ct * cp * v0 + (sf * st * cp - cf * sp) * v1 + (cf * st * cp + sf * sp) * v2
    OUT[4] = ct * sp * v0 + (sf * st * sp + cf * cp) * v1 + (cf * st * sp - sf * cp) * v2
    OUT[5] = -st * v0 + sf * ct * v1 + cf * ct * v2
    OUT[0], OUT[1], OUT[2] = X[X_X2 + 6], X[X_X2 + 7], X[X_X2 + 8]
    OUT[6], OUT[7], OUT[8] = phi, th, psi
    OUT[12], OUT[13], OUT[14] = p, q, r


def _record(X, C, S, g, has_g, OUT, B, k, e0, extra, H, fused, u0):
    """``_outputs``, then one row of the simulation's records: B[k, e0:e0+21] = ζ̂, R_t(η̂) v̂, η̂, the
    bias estimates of EKF1 and EKF2, ``extra`` (6 values); H[k] = P1 (36), P2 (81), v̂ (3); when ``fused``,
    B[k, u0:u0+15] = ν1, ν2, √diag S1, √diag S2, NIS1, NIS2 of the last vision update, 1.0."""
    outputs(X, C, g, has_g, OUT)
    for i in range(9):
        B[k, e0 + i] = OUT[i]
    for i in range(3):
        B[k, e0 + 9 + i] = X[X_X1 + 3 + i]
        B[k, e0 + 12 + i] = X[X_X2 + 3 + i]
    for i in range(6):
        B[k, e0 + 15 + i] = extra[i]
    for i in range(36):
        H[k, i] = X[X_P1 + i]
    for i in range(81):
        H[k, 36 + i] = X[X_P2 + i]
    for i in range(3):
        H[k, 117 + i] = X[X_X2 + i]
    if fused:
        D = S[S_D:S_D + 26]
        for i in range(6):
            B[k, u0 + i] = D[i]
        for i in range(3):
            B[k, u0 + 6 + i] = math.sqrt(D[6 + 4 * i])
            B[k, u0 + 9 + i] = math.sqrt(D[15 + 4 * i])
        B[k, u0 + 12] = D[24]
        B[k, u0 + 13] = D[25]
        B[k, u0 + 14] = 1.0


if njit is not None:
    _jit = njit(cache=True, error_model="numpy")
    _sandwich = _jit(_sandwich)
    _all_finite = _jit(_all_finite)
    _sandwich_ekf2 = _jit(_sandwich_ekf2)
    sandwich, sandwich_ekf2 = _sandwich, _sandwich_ekf2
    propagate = _jit(_propagate)
    update = _jit(_update)
    wrap_pi = _jit(_wrap_pi)
    imu_step = _jit(_imu_step)
    fuse = _jit(_fuse)
    outputs = _jit(_outputs)
    record = _jit(_record)
else:  # pragma: no cover
    propagate = update = wrap_pi = imu_step = fuse = outputs = record = sandwich = sandwich_ekf2 = None
AVAILABLE = propagate is not None
