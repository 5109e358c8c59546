"""The estimator's equations, compiled (one source): EKF1 (eq. (49)-(50)), the transform (57), EKF2 (eq. (58)-(61))
and the Joseph-form update (53), one function each, and the cascade's steps that chain them.

``omega_hat``, ``accel_transform``, ``coupling_block``, ``ekf1_model``, ``ekf2_model`` are the model; the
structured filters (``attitude.py``, ``position.py``: float32 and ``impl="python"``) and the filterpy path call
them too. ``propagate`` (one IMU step of both filters), ``update``, and on the cascade's flat state vector
(layout below, so that a call passes few arguments) ``imu_step`` (a prediction and the replay history's copy),
``fuse`` (a vision update and its diagnostics), ``outputs`` (the controller's estimates) and ``record`` (the
outputs and the simulation's row of records in the same call). Oracles: filterpy's EKF
(``qsim.estimation.reference``), closed-form steady states and finite-difference Jacobians
(``tests/unit/test_estimation.py``).
"""

from __future__ import annotations

import math

import numpy as np

from qsim import _jit as _jit_mod
from qsim._jit import cos, exp, kernel, like, sin
from qsim.kinematics import rr_inv_apply, rt_entries

__all__ = ["AVAILABLE", "omega_hat", "accel_transform", "coupling_block", "ekf1_model", "ekf2_model", "propagate", "update",
           "imu_step", "fuse", "outputs", "record", "NX", "NC", "NS", "NOUT"]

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


def _omega_hat(As, g0, g1, g2, b0, b1, b2):
    """ω̂ = A_s (ω_m − b̂), the gyro in K_H with EKF1's bias removed."""
    d0, d1, d2 = g0 - b0, g1 - b1, g2 - b2
    return (As[0, 0] * d0 + As[0, 1] * d1 + As[0, 2] * d2, As[1, 0] * d0 + As[1, 1] * d1 + As[1, 2] * d2,
            As[2, 0] * d0 + As[2, 1] * d1 + As[2, 2] * d2)


def _accel_transform(As, ps, grav, a0, a1, a2, p, q, r, bx, by, bz, r20, r21, r22):
    """Transform (57) with E20 (G = (0, 0, +g)): a_t = A_s a_s − β̂ × p_s − ω̂ × (ω̂ × p_s) − R_tᵀ G, with
    (r20, r21, r22) the last row of R_t(η̂)."""
    px, py, pz = ps[0], ps[1], ps[2]
    cx, cy, cz = q * pz - r * py, r * px - p * pz, p * py - q * px
    ccx, ccy, ccz = q * cz - r * cy, r * cx - p * cz, p * cy - q * cx
    bpx, bpy, bpz = by * pz - bz * py, bz * px - bx * pz, bx * py - by * px
    return (As[0, 0] * a0 + As[0, 1] * a1 + As[0, 2] * a2 - bpx - ccx - grav * r20,
            As[1, 0] * a0 + As[1, 1] * a1 + As[1, 2] * a2 - bpy - ccy - grav * r21,
            As[2, 0] * a0 + As[2, 1] * a1 + As[2, 2] * a2 - bpz - ccz - grav * r22)


def _coupling_block(P1, grav, sf, cf, st, ct, T, rho):
    """EKF1's attitude covariance as EKF2 velocity process noise κ T² J_g Σ_η J_gᵀ, κ = (1+ρ)/(1−ρ), ρ = e^(−T/τ)
    (not in the paper, ``EstimatorConfig.attitude_coupling``): J_g = ∂(R_tᵀ G)/∂(Φ, Θ). Returns the upper
    triangle (e00, e01, e02, e11, e12, e22). ``rho``: e^(−T/τ), from the caller with its sines and cosines."""
    one = like(T, 1.0)
    kc = (one + rho) / (one - rho) * (T * T)
    p00, p01, p11 = P1[0, 0], P1[0, 1], P1[1, 1]
    j01 = -grav * ct
    j10, j11 = grav * ct * cf, -grav * st * sf
    j20, j21 = -grav * ct * sf, -grav * st * cf
    u00, u01 = j01 * p01, j01 * p11
    u10, u11 = j10 * p00 + j11 * p01, j10 * p01 + j11 * p11
    u20, u21 = j20 * p00 + j21 * p01, j20 * p01 + j21 * p11
    return (kc * u01 * j01, kc * (u00 * j10 + u01 * j11), kc * (u00 * j20 + u01 * j21),
            kc * (u10 * j10 + u11 * j11), kc * (u10 * j20 + u11 * j21), kc * (u20 * j20 + u21 * j21))


def _ekf1_model(As, phi, th, psi, sf, cf, st, ct, p, q, r, T, qg):
    """EKF1's prediction of eq. (49)-(50) with E18 (R_r⁻¹, not R_r) and E1, for ω̂ = (p, q, r):
    the new attitude η + T R_r⁻¹(η) ω̂, rows 0-2 of F = [I + T J | −T R_r⁻¹ A_s] (row-major, 18 values;
    J = ∂(R_r⁻¹ ω̂)/∂η, EQUATIONS.md §2.6) and Q's attitude block T² σ_ω R_r⁻¹R_r⁻ᵀ (row-major, 9 values).
    (sf, cf, st, ct): sines and cosines of Φ and Θ, from the caller."""
    one, zero = like(T, 1.0), like(T, 0.0)
    tt = st / ct
    ict = one / ct
    m01, m02, m21, m22 = sf * tt, cf * tt, sf * ict, cf * ict  # R_r⁻¹ (eq. (4) with E1)
    A = cf * q - sf * r
    B = sf * q + cf * r
    eta = (phi + T * (p + m01 * q + m02 * r), th + T * A, psi + T * B * ict)
    mT = -T
    M00, M01, M02 = As[0, 0] + m01 * As[1, 0] + m02 * As[2, 0], As[0, 1] + m01 * As[1, 1] + m02 * As[2, 1], \
        As[0, 2] + m01 * As[1, 2] + m02 * As[2, 2]
    M10, M11, M12 = cf * As[1, 0] - sf * As[2, 0], cf * As[1, 1] - sf * As[2, 1], cf * As[1, 2] - sf * As[2, 2]
    M20, M21, M22 = m21 * As[1, 0] + m22 * As[2, 0], m21 * As[1, 1] + m22 * As[2, 1], m21 * As[1, 2] + m22 * As[2, 2]
    F = (one + T * A * tt, T * B * ict * ict, zero, mT * M00, mT * M01, mT * M02,
         -T * B, one, zero, mT * M10, mT * M11, mT * M12,
         T * A * ict, T * B * st * ict * ict, one, mT * M20, mT * M21, mT * M22)
    t2g = T * T * qg
    q02 = t2g * tt * ict  # R_r⁻¹ R_r⁻ᵀ = [[1 + T_Θ², 0, T_Θ/C_Θ], [0, 1, 0], [T_Θ/C_Θ, 0, 1/C_Θ²]]
    Q = (t2g * (one + tt * tt), zero, q02, zero, t2g, zero, q02, zero, t2g * ict * ict)
    return eta, F, Q


def _propagate(x1, P1, x2, P2, g, a, w_prev, has_prev, T, T_prev, As, ps, c, F1, F2, W, w_out):
    """Predict both filters over T with the inputs of the previous IMU sample (gyro g, accelerometer a, K_S)
    and EKF1's posterior at that sample. c = (grav, σ_ω, σ_ω,b, σ_a, σ_a,b, σ_v, τ (≤ 0: no coupling)).
    Writes ω̂ into w_out; updates x1 (6), P1 (6, 6), x2 (9), P2 (9, 9) in place."""
    grav, qg, qb, qa, qab, qp, tau = c[0], c[1], c[2], c[3], c[4], c[5], c[6]
    zero = like(grav, 0.0)
    phi, th, psi = x1[0], x1[1], x1[2]
    p, q, r = omega_hat(As, g[0], g[1], g[2], x1[3], x1[4], x1[5])
    w_out[0], w_out[1], w_out[2] = p, q, r
    if has_prev:
        iT = like(grav, 1.0) / T_prev
        bx, by, bz = (p - w_prev[0]) * iT, (q - w_prev[1]) * iT, (r - w_prev[2]) * iT
    else:
        bx = by = bz = zero
    sf, cf = sin(phi), cos(phi)
    st, ct = sin(th), cos(th)
    sp, cp = sin(psi), cos(psi)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rt_entries(cf, sf, ct, st, cp, sp)
    at0, at1, at2 = accel_transform(As, ps, grav, a[0], a[1], a[2], p, q, r, bx, by, bz, r20, r21, r22)
    # EKF2 process noise: T² σ_a I (+ the attitude coupling with EKF1's posterior Σ_η, before EKF1 predicts)
    T2 = T * T
    e00 = e01 = e02 = e11 = e12 = e22 = zero
    if tau > 0.0:
        e00, e01, e02, e11, e12, e22 = coupling_block(P1, grav, sf, cf, st, ct, T, exp(-T / tau))
    # ---- EKF1 (49)-(50)
    eta, Fr, Qa = ekf1_model(As, phi, th, psi, sf, cf, st, ct, p, q, r, T, qg)
    for i in range(6):
        for j in range(6):
            F1[i, j] = 1.0 if i == j else 0.0
    for i in range(3):
        for j in range(6):
            F1[i, j] = Fr[6 * i + j]
    sandwich(F1, P1, W, 6)
    P1[0, 0] += Qa[0]
    P1[1, 1] += Qa[4]
    P1[2, 2] += Qa[8]
    P1[0, 2] += Qa[2]
    P1[2, 0] += Qa[6]
    for i in range(3, 6):
        P1[i, i] += T2 * qb
    x1[0], x1[1], x1[2] = eta[0], eta[1], eta[2]
    # ---- EKF2 (58)-(61)
    vn, dz, Fv = ekf2_model(As, x2[0], x2[1], x2[2], x2[3], x2[4], x2[5], p, q, r, at0, at1, at2,
                            r00, r01, r02, r10, r11, r12, r20, r21, r22, T)
    for i in range(9):
        for j in range(9):
            F2[i, j] = 1.0 if i == j else 0.0
    for i in range(3):
        for j in range(3):
            F2[i, j] = Fv[3 * i + j]
            F2[6 + i, j] = Fv[9 + 3 * i + j]
            F2[i, 3 + j] = -T * As[i, j]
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
    x2[0], x2[1], x2[2] = vn[0], vn[1], vn[2]
    x2[6] += dz[0]
    x2[7] += dz[1]
    x2[8] += dz[2]


def _ekf2_model(As, v0, v1, v2, b0, b1, b2, p, q, r, at0, at1, at2, r00, r01, r02, r10, r11, r12, r20, r21, r22, T):
    """EKF2's prediction, eq. (58)-(61) with E21 (a = v̇ + ω × v) and E22 (− A_s a_s,n): the new velocity
    v − T ω̂ × v − T A_s a_b + T a_t, the position increment T R_t(η̂) v, and F's changing entries: rows 0-2 and
    6-8 of its first column block, I − T[ω̂×] and T R_t(η̂) (row-major, 18 values; F[0:3, 3:6] = −T A_s)."""
    one = like(T, 1.0)
    vn = (v0 - T * (q * v2 - r * v1) - T * (As[0, 0] * b0 + As[0, 1] * b1 + As[0, 2] * b2) + T * at0,
          v1 - T * (r * v0 - p * v2) - T * (As[1, 0] * b0 + As[1, 1] * b1 + As[1, 2] * b2) + T * at1,
          v2 - T * (p * v1 - q * v0) - T * (As[2, 0] * b0 + As[2, 1] * b1 + As[2, 2] * b2) + T * at2)
    dz = (T * (r00 * v0 + r01 * v1 + r02 * v2), T * (r10 * v0 + r11 * v1 + r12 * v2),
          T * (r20 * v0 + r21 * v1 + r22 * v2))
    Tx, Ty, Tz = T * p, T * q, T * r
    Fv = (one, Tz, -Ty, -Tz, one, Tx, Ty, -Tx, one,
          T * r00, T * r01, T * r02, T * r10, T * r11, T * r12, T * r20, T * r21, T * r22)
    return vn, dz, Fv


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
    idet = like(a, 1.0) / (a * A_ + b * B_ + c * C_)
    D_, E_, F_ = a * f - c * c, b * c - a * e, a * d - b * b
    n0, n1, n2 = nu[0], nu[1], nu[2]
    nis = (A_ * n0 * n0 + D_ * n1 * n1 + F_ * n2 * n2 + like(a, 2.0) * (B_ * n0 * n1 + C_ * n0 * n2 + E_ * n1 * n2)) * idet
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
        p, q, r = omega_hat(C[C_AS:C_AS + 9].reshape((3, 3)), g[0], g[1], g[2], b0, b1, b2)
    else:
        p = q = r = b0 * 0.0
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(th)
    OUT[9], OUT[10], OUT[11] = rr_inv_apply(cf, sf, ct, math.tan(th), p, q, r)  # η̇ = R_r⁻¹(η̂) ω̂ (E1, E27)
    v0, v1, v2 = X[X_X2], X[X_X2 + 1], X[X_X2 + 2]
    st, cp, sp = math.sin(th), math.cos(psi), math.sin(psi)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rt_entries(cf, sf, ct, st, cp, sp)  # ζ̇ = R_t(η̂) v̂
    OUT[3] = r00 * v0 + r01 * v1 + r02 * v2
    OUT[4] = r10 * v0 + r11 * v1 + r12 * v2
    OUT[5] = r20 * v0 + r21 * v1 + r22 * v2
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


_sandwich = kernel(_sandwich)
_all_finite = kernel(_all_finite)
_sandwich_ekf2 = kernel(_sandwich_ekf2)
sandwich, sandwich_ekf2 = _sandwich, _sandwich_ekf2
omega_hat = kernel(_omega_hat)
accel_transform = kernel(_accel_transform)
coupling_block = kernel(_coupling_block)
ekf1_model = kernel(_ekf1_model)
ekf2_model = kernel(_ekf2_model)
propagate = kernel(_propagate)
update = kernel(_update)
wrap_pi = kernel(_wrap_pi)
imu_step = kernel(_imu_step)
fuse = kernel(_fuse)
outputs = kernel(_outputs)
record = kernel(_record)
AVAILABLE = _jit_mod.AVAILABLE
