"""The estimator's equations, compiled (one source): EKF1 (eq. (49)-(50)), the transform (57), EKF2 (eq. (58)-(61))
and the Joseph-form update (53), one function each, and the cascade's steps that chain them.

``omega_hat``, ``accel_transform``, ``coupling_block``, ``ekf1_model``, ``ekf2_model`` are the model,
``ekf1_covariance``, ``ekf2_covariance`` (F P Fᵀ + Q) and ``update`` the covariance algebra, ``accumulate`` how a
state sums its increments. Each serves float64 and float32 (its float32 specialisation: literals by
``_jit.like``, inputs by ``_jit.cast``). ``propagate`` (one IMU step of both filters), and on the cascade's flat
state vector (layout below, so that a call passes few arguments) ``imu_step`` (a prediction and the replay
history's copy), ``fuse`` (a vision update and its diagnostics), ``outputs`` (the controller's estimates) and
``record`` (the outputs and the simulation's row of records in the same call) are the cascade's steps, which
``qsim.estimation.cascade.CascadeEstimator`` calls and nothing else implements. Oracles (in the tests): filterpy's
EKF in the cascade's step order written in numpy (``tests/oracles/cascade.py``), closed-form steady states and
finite-difference Jacobians (``tests/unit/test_estimation.py``).
"""

from __future__ import annotations

import math

import numpy as np

from qsim import _jit as _jit_mod
from qsim._jit import cast, cos, exp, kernel, like, sin, single, sqrt, tan
from qsim.kinematics import rr_inv_apply, rt_entries, wrap
from qsim.sensors._kernels import B_OUT, imu_sample

__all__ = ["AVAILABLE", "omega_hat", "accel_transform", "coupling_block", "ekf1_model", "ekf2_model", "ekf2_cross",
           "ekf1_covariance", "ekf2_covariance", "accumulate", "propagate", "update", "imu_step", "fuse", "outputs",
           "record", "NX", "NX_STATE", "NC", "NS", "NOUT"]

# The cascade's fast path keeps both filters in one flat vector X (float64, or float32 for precision float32), so that a snapshot (the replay
# history) is one copy and a kernel call passes one array: x1 (6), P1 (6×6), x2 (9), P2 (9×9), ω̂ of the
# previous IMU sample (3) and whether there is one (1.0/0.0).
X_X1, X_P1, X_X2, X_P2, X_WP, X_HP = 0, 6, 42, 51, 132, 135
# then the rounding error the float32 specialisation carries with each state (compensated summation, see
# ``accumulate``; zero and unused in float64): of x1 (6) and of x2 (9)
X_E1, X_E2 = 136, 142
NX = 151
# with ``estimator.attitude_coupling_model = "state"`` X goes on: EKF2's estimate ĉ of EKF1's error (6: attitude,
# gyro bias; truth − EKF1's estimate) and the covariance of (EKF2's error, EKF1's error) (15 × 15), whose (0:9, 0:9)
# block is kept equal to P2 above. The kernels tell the two layouts apart by X's length.
X_XC, X_PJ = 151, 157
NX_STATE = 382
# constants C: A_s (3×3, row-major), p_s (3), c of _propagate (7), R of EKF1 and EKF2 (per axis)
C_AS, C_PS, C_C, C_R1, C_R2 = 0, 9, 12, 19, 20
NC = 21
# scratch S: F1 (6×6), F2 (9×9), W (9×9), ω̂ out (3), K (up to 9×3), A (up to 9×9), then the last vision
# update's diagnostics D: ν1 (3), ν2 (3), S1 (3×3), S2 (3×3), NIS1, NIS2
S_F1, S_F2, S_W, S_WO, S_K, S_A, S_D = 0, 36, 117, 198, 201, 228, 309
# then the joint filter's scratch ("state" coupling model): Fj (15×15), W (15×15), K (15×3), A (15×15), x (15),
# EKF1's gain K1 (6×3)
S_FJ, S_WJ, S_KJ, S_AJ, S_XJ, S_K1 = 335, 560, 785, 830, 1055, 1070
NS = 1088
# outputs: ζ̂ (3), R_t(η̂) v̂ (3), η̂ (3), R_r⁻¹(η̂) ω̂ (3), ω̂ (3)
NOUT = 15


def _sandwich(F, P, W, n):
    """P ← F P Fᵀ (n × n), W is scratch. The sums start from a zero of P's type (float32 sums in float32)."""
    zero = like(P[0, 0], 0.0)
    for i in range(n):
        for j in range(n):
            s = zero
            for k in range(n):
                s += F[i, k] * P[k, j]
            W[i, j] = s
    for i in range(n):
        for j in range(n):
            s = zero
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
    zero = like(P[0, 0], 0.0)
    for j in range(9):  # W = F P
        for i in range(3):
            s = zero
            for k in range(6):
                s += F[i, k] * P[k, j]
            W[i, j] = s
        for i in range(3, 6):
            W[i, j] = zero + F[i, i] * P[i, j]
        for i in range(6, 9):
            s = zero
            for k in range(3):
                s += F[i, k] * P[k, j]
            W[i, j] = s + F[i, i] * P[i, j]
    if not _all_finite(W, 9):
        for i in range(9):
            for j in range(9):
                s = zero
                for k in range(9):
                    s += W[i, k] * F[j, k]
                P[i, j] = s
        return
    for i in range(9):  # P = W Fᵀ
        for j in range(3):
            s = zero
            for k in range(6):
                s += W[i, k] * F[j, k]
            P[i, j] = s
        for j in range(3, 6):
            P[i, j] = zero + W[i, j] * F[j, j]
        for j in range(6, 9):
            s = zero
            for k in range(3):
                s += W[i, k] * F[j, k]
            P[i, j] = s + W[i, j] * F[j, j]


def _accumulate(x, e, i, d):
    """x[i] += d for the increments that land on large states: EKF2's position step ζ += T R_t(η̂) v̂ and every
    Kalman correction x += K ν (the other prediction steps are written as one expression of the model).

    In float64 a plain sum. In float32 a compensated (Kahan) sum, e[i] carrying what the rounding of x[i] lost:
    a state such as the position ζ ≈ 2 m has a float32 spacing of 2.4e-7 m, and its increments (T R_t v̂ ≈ 5e-3 m
    a step, K ν ≈ 0.1 mm an update) are rounded to that spacing at every step and every update; the plain float32 sum makes
    that a random walk the filter only slowly pulls back (about 1 µm at the `precision` scenario's worst), the
    compensated sum keeps it at one rounding of x[i]. Every operation is still a float32 one (no wider
    accumulator): this is how a single-precision target would do it (paper Section 8)."""
    if single(d):
        y = d - e[i]
        t = x[i] + y
        e[i] = (t - x[i]) - y
        x[i] = t
    else:
        x[i] += d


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
    J = ∂(R_r⁻¹ ω̂)/∂η, docs/equations.md §2.6) and Q's attitude block T² σ_ω R_r⁻¹R_r⁻ᵀ (row-major, 9 values).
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


def _propagate(x1, P1, x2, P2, e1, e2, g, a, w_prev, has_prev, T, T_prev, As, ps, c, F1, F2, W, w_out):
    """Predict both filters over T with the inputs of the previous IMU sample (gyro g, accelerometer a, K_S)
    and EKF1's posterior at that sample. c = (grav, σ_ω, σ_ω,b, σ_a, σ_a,b, σ_v, τ (≤ 0: no coupling)).
    Writes ω̂ into w_out; updates x1 (6), P1 (6, 6), x2 (9), P2 (9, 9) in place (e1, e2: their rounding
    errors, see ``accumulate``)."""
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
    ekf1_covariance(P1, Fr, Qa, T2 * qb, F1, W)
    x1[0], x1[1], x1[2] = eta[0], eta[1], eta[2]
    # ---- EKF2 (58)-(61)
    vn, dz, Fv = ekf2_model(As, x2[0], x2[1], x2[2], x2[3], x2[4], x2[5], p, q, r, at0, at1, at2,
                            r00, r01, r02, r10, r11, r12, r20, r21, r22, T)
    ekf2_covariance(P2, Fv, As, T, T2 * qa, T2 * qab, T2 * qp, e00, e01, e02, e11, e12, e22, F2, W)
    x2[0], x2[1], x2[2] = vn[0], vn[1], vn[2]
    accumulate(x2, e2, 6, dz[0])
    accumulate(x2, e2, 7, dz[1])
    accumulate(x2, e2, 8, dz[2])


def _ekf1_covariance(P1, Fr, Qa, qb, F1, W):
    """EKF1's covariance prediction P1 ← F1 P1 F1ᵀ + Q1 (eq. (50)): F1 = I with rows 0-2 = ``Fr`` and
    Q1 = blkdiag(``Qa``, ``qb`` I₃), ``Fr``, ``Qa`` as ``ekf1_model`` returns them, ``qb`` = T² σ_ω,b. F1 and
    W (6 × 6 or larger) are scratch; F1 is left holding the Jacobian."""
    for i in range(6):
        for j in range(6):
            F1[i, j] = 1.0 if i == j else 0.0
    for i in range(3):
        for j in range(6):
            F1[i, j] = Fr[6 * i + j]
    sandwich(F1, P1, W, 6)
    P1[0, 0] += Qa[0]  # Qa's structural zeros (0,1), (1,0), (1,2), (2,1) are not added
    P1[1, 1] += Qa[4]
    P1[2, 2] += Qa[8]
    P1[0, 2] += Qa[2]
    P1[2, 0] += Qa[6]
    for i in range(3, 6):
        P1[i, i] += qb


def _ekf2_covariance(P2, Fv, As, T, qv, qab, qp, e00, e01, e02, e11, e12, e22, F2, W):
    """EKF2's covariance prediction P2 ← F2 P2 F2ᵀ + Q2 (eq. (58)-(61)): F2 = [[I − T[ω̂×], −T A_s, 0], [0, I, 0],
    [T R_t, 0, I]] from ``Fv`` (as ``ekf2_model`` returns it) and Q2 = blkdiag(``qv`` I₃ + E, ``qab`` I₃, ``qp`` I₃),
    ``qv``, ``qab``, ``qp`` = T² σ_a, T² σ_a,b, T² σ_v, E the attitude coupling (upper triangle e.., zero without
    it). F2 (9 × 9) and W (9 × 9) are scratch; F2 is left holding the Jacobian."""
    for i in range(9):
        for j in range(9):
            F2[i, j] = 1.0 if i == j else 0.0
    for i in range(3):
        for j in range(3):
            F2[i, j] = Fv[3 * i + j]
            F2[6 + i, j] = Fv[9 + 3 * i + j]
            F2[i, 3 + j] = -T * As[i, j]
    _sandwich_ekf2(F2, P2, W)
    P2[0, 0] += qv + e00
    P2[1, 1] += qv + e11
    P2[2, 2] += qv + e22
    P2[0, 1] += e01
    P2[1, 0] += e01
    P2[0, 2] += e02
    P2[2, 0] += e02
    P2[1, 2] += e12
    P2[2, 1] += e12
    for i in range(3, 6):
        P2[i, i] += qab
    for i in range(6, 9):
        P2[i, i] += qp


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

def _ekf2_cross(As, grav, sf, cf, st, ct, sp, cp, v0, v1, v2, r00, r10, r20, u0, u1, u2, T):
    """G = ∂(EKF2's prediction (58)-(61) with (57))/∂(EKF1's state η, b_ω) (not in the paper,
    ``attitude_coupling_model = "state"``): how EKF1's error e₁ = (δη, δb_ω) (truth − estimate) moves EKF2's.
    Velocity rows: −T J_g δη through the gravity term R_t(η̂)ᵀG of (57) (J_g as in ``_coupling_block``) and
    −T [v×] A_s δb through −T ω̂ × v (ω̂ = A_s (ω_m − b̂)); the lever-arm terms of (57) in ω̂ are left out
    (|ω̂|·|p_s| ≪ g·δη). Position rows: T ∂(R_t(η) v)/∂η = T [(R_t e₁) × u, (R_z(ψ) e₂) × u, e₃ × u] with
    u = R_t(η̂) v (R_t = R_z R_y R_x) and (r00, r10, r20) R_t's first column. Returns (Gv: 3 × 6, Gz: 3 × 3 over
    η; row-major)."""
    zero = like(T, 0.0)
    mT = -T
    j01 = -grav * ct
    j10, j11 = grav * ct * cf, -grav * st * sf
    j20, j21 = -grav * ct * sf, -grav * st * cf
    # −T [v×] A_s, [v×] = [[0, −v2, v1], [v2, 0, −v0], [−v1, v0, 0]]
    w00, w01, w02 = -v2 * As[1, 0] + v1 * As[2, 0], -v2 * As[1, 1] + v1 * As[2, 1], -v2 * As[1, 2] + v1 * As[2, 2]
    w10, w11, w12 = v2 * As[0, 0] - v0 * As[2, 0], v2 * As[0, 1] - v0 * As[2, 1], v2 * As[0, 2] - v0 * As[2, 2]
    w20, w21, w22 = -v1 * As[0, 0] + v0 * As[1, 0], -v1 * As[0, 1] + v0 * As[1, 1], -v1 * As[0, 2] + v0 * As[1, 2]
    Gv = (zero, mT * j01, zero, mT * w00, mT * w01, mT * w02,
          mT * j10, mT * j11, zero, mT * w10, mT * w11, mT * w12,
          mT * j20, mT * j21, zero, mT * w20, mT * w21, mT * w22)
    a0, a1, a2 = r00, r10, r20  # R_t e1
    b0, b1 = -sp, cp  # R_z e2 (third component 0)
    Gz = (T * (a1 * u2 - a2 * u1), T * (b1 * u2), T * (-u1),
          T * (a2 * u0 - a0 * u2), T * (-b0 * u2), T * u0,
          T * (a0 * u1 - a1 * u0), T * (b0 * u1 - b1 * u0), zero)
    return Gv, Gz


def _joint_predict(X, S, Gv, Gz, c, Qa, T):
    """The "state" coupling model's prediction, after ``_propagate`` (which has predicted x1, P1 and x2 and left
    EKF1's F1 and EKF2's F2 in S): EKF2's mean gains G ĉ, ĉ ← F1 ĉ, and the joint covariance of (e₂, e₁)
    Pj ← Fj Pj Fjᵀ + blkdiag(Q2, Q1), Fj = [[F2, G], [0, F1]]; P2 ← Pj[0:9, 0:9]. ``Qa``: EKF1's attitude
    block of Q1 (``_ekf1_model``); c as in ``_propagate``."""
    qb, qa, qab, qp = c[2], c[3], c[4], c[5]
    T2 = T * T
    F1 = S[S_F1:S_F1 + 36].reshape((6, 6))
    F2 = S[S_F2:S_F2 + 81].reshape((9, 9))
    Fj = S[S_FJ:S_FJ + 225].reshape((15, 15))
    Wj = S[S_WJ:S_WJ + 225].reshape((15, 15))
    Pj = X[X_PJ:X_PJ + 225].reshape((15, 15))
    xc = X[X_XC:X_XC + 6]
    x2 = X[X_X2:X_X2 + 9]
    for i in range(3):
        s = 0.0
        for j in range(6):
            s += Gv[6 * i + j] * xc[j]
        x2[i] += s
        s = 0.0
        for j in range(3):
            s += Gz[3 * i + j] * xc[j]
        x2[6 + i] += s
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += F1[i, j] * xc[j]
        Wj[0, i] = s
    for i in range(6):
        xc[i] = Wj[0, i]
    for i in range(15):
        for j in range(15):
            Fj[i, j] = 0.0
    for i in range(9):
        for j in range(9):
            Fj[i, j] = F2[i, j]
    for i in range(3):
        for j in range(6):
            Fj[i, 9 + j] = Gv[6 * i + j]
        for j in range(3):
            Fj[6 + i, 9 + j] = Gz[3 * i + j]
    for i in range(6):
        for j in range(6):
            Fj[9 + i, 9 + j] = F1[i, j]
    sandwich(Fj, Pj, Wj, 15)
    for i in range(3):
        Pj[i, i] += T2 * qa
        Pj[3 + i, 3 + i] += T2 * qab
        Pj[6 + i, 6 + i] += T2 * qp
        Pj[12 + i, 12 + i] += T2 * qb
    for i in range(3):
        for j in range(3):
            Pj[9 + i, 9 + j] += Qa[3 * i + j]
    P2 = X[X_P2:X_P2 + 81].reshape((9, 9))
    for i in range(9):
        for j in range(9):
            P2[i, j] = Pj[i, j]


def _joint_fuse(X, C, S, nu2):
    """The "state" coupling model's vision update of EKF2, after EKF1's (whose gain K1 is in S[S_K1]): the
    Joseph update (53) of the joint (EKF2's state, ĉ) with the position (EKF1's error seen through EKF2's
    innovations), then EKF1's update applied to the error EKF2 carries: e₁ ← (I − K1 H1) e₁ − K1 v₁, i.e.
    ĉ ← (I − K1 H1) ĉ, Pj's e₁ rows and columns × (I − K1 H1), + r₁ K1 K1ᵀ. Returns EKF2's NIS; P2 ← Pj[0:9, 0:9]."""
    Pj = X[X_PJ:X_PJ + 225].reshape((15, 15))
    xj = S[S_XJ:S_XJ + 15]
    for i in range(9):
        xj[i] = X[X_X2 + i]
    for i in range(6):
        xj[9 + i] = X[X_XC + i]
    D = S[S_D:S_D + 26]
    # (xe = xj: the joint model runs in float64 only, where accumulate is a plain sum and reads no xe)
    nis = update(Pj, xj, xj, 6, nu2, C[C_R2], D[15:24].reshape((3, 3)), S[S_KJ:S_KJ + 45].reshape((15, 3)),
                 S[S_AJ:S_AJ + 225].reshape((15, 15)))
    K1 = S[S_K1:S_K1 + 18].reshape((6, 3))
    W = S[S_WJ:S_WJ + 225].reshape((15, 15))
    for j in range(15):  # rows 9..14 ← (I − K1 H1) rows
        for i in range(6):
            W[i, j] = Pj[9 + i, j] - (K1[i, 0] * Pj[9, j] + K1[i, 1] * Pj[10, j] + K1[i, 2] * Pj[11, j])
    for j in range(15):
        for i in range(6):
            Pj[9 + i, j] = W[i, j]
    for i in range(15):  # columns 9..14 ← × (I − K1 H1)ᵀ
        for j in range(6):
            W[i, j] = Pj[i, 9 + j] - (Pj[i, 9] * K1[j, 0] + Pj[i, 10] * K1[j, 1] + Pj[i, 11] * K1[j, 2])
    for i in range(15):
        for j in range(6):
            Pj[i, 9 + j] = W[i, j]
    r1 = C[C_R1]
    for i in range(6):
        for j in range(6):
            Pj[9 + i, 9 + j] += r1 * (K1[i, 0] * K1[j, 0] + K1[i, 1] * K1[j, 1] + K1[i, 2] * K1[j, 2])
    for i in range(6):
        W[0, i] = xj[9 + i] - (K1[i, 0] * xj[9] + K1[i, 1] * xj[10] + K1[i, 2] * xj[11])
    for i in range(9):
        X[X_X2 + i] = xj[i]
    for i in range(6):
        X[X_XC + i] = W[0, i]
    P2 = X[X_P2:X_P2 + 81].reshape((9, 9))
    for i in range(9):
        for j in range(9):
            P2[i, j] = Pj[i, j]
    return nis


def _update(P, x, xe, i0, nu, r, S_out, K, A):
    """Joseph-form update for a measurement of x[i0:i0+3] with R = r I.
    Updates x (with its rounding errors xe, see ``accumulate``) and P in place, writes S into S_out, returns
    the NIS."""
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
        accumulate(x, xe, i, K[i, 0] * n0 + K[i, 1] * n1 + K[i, 2] * n2)
    for i in range(n):  # A = (I − K C) P
        for j in range(n):
            A[i, j] = P[i, j] - (K[i, 0] * P[i0, j] + K[i, 1] * P[i0 + 1, j] + K[i, 2] * P[i0 + 2, j])
    for i in range(n):  # P = A − (A Cᵀ − r K) Kᵀ
        g0, g1, g2 = A[i, i0] - r * K[i, 0], A[i, i0 + 1] - r * K[i, 1], A[i, i0 + 2] - r * K[i, 2]
        for j in range(n):
            P[i, j] = A[i, j] - (g0 * K[j, 0] + g1 * K[j, 1] + g2 * K[j, 2])
    return nis


def _imu_step(X, C, S, v, T, T_prev, R, slot):
    """``_propagate`` on the flat state X (layout above) with the previous IMU sample v (gyro, accelerometer:
    6 values); ω̂ of that sample becomes X's previous ω̂. With ``slot`` ≥ 0 the new state is copied to row
    ``slot`` of R (the replay history)."""
    wp = X[X_WP:X_WP + 3]
    w_out = S[S_WO:S_WO + 3]
    x0 = X[0]  # the inputs in X's precision (float32 state: float32 inputs; float64: as they are)
    g = (cast(x0, v[0]), cast(x0, v[1]), cast(x0, v[2]))
    a = (cast(x0, v[3]), cast(x0, v[4]), cast(x0, v[5]))
    T, T_prev = cast(x0, T), cast(x0, T_prev)
    joint = X.shape[0] > NX
    if joint:  # G and EKF1's Q at the prior (the "state" coupling model)
        As = C[C_AS:C_AS + 9].reshape((3, 3))
        phi, th, psi = X[X_X1], X[X_X1 + 1], X[X_X1 + 2]
        p, q, r = omega_hat(As, g[0], g[1], g[2], X[X_X1 + 3], X[X_X1 + 4], X[X_X1 + 5])
        sf, cf, st, ct, sp, cp = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.sin(psi), math.cos(psi)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rt_entries(cf, sf, ct, st, cp, sp)
        v0, v1, v2 = X[X_X2], X[X_X2 + 1], X[X_X2 + 2]
        u0, u1, u2 = r00 * v0 + r01 * v1 + r02 * v2, r10 * v0 + r11 * v1 + r12 * v2, r20 * v0 + r21 * v1 + r22 * v2
        Gv, Gz = ekf2_cross(As, C[C_C], sf, cf, st, ct, sp, cp, v0, v1, v2, r00, r10, r20, u0, u1, u2, T)
        Qa = ekf1_model(As, phi, th, psi, sf, cf, st, ct, p, q, r, T, C[C_C + 1])[2]
    propagate(X[X_X1:X_X1 + 6], X[X_P1:X_P1 + 36].reshape((6, 6)), X[X_X2:X_X2 + 9],
              X[X_P2:X_P2 + 81].reshape((9, 9)), X[X_E1:X_E1 + 6], X[X_E2:X_E2 + 9], g, a, wp, X[X_HP] != 0.0,
              T, T_prev,
              C[C_AS:C_AS + 9].reshape((3, 3)), C[C_PS:C_PS + 3], C[C_C:C_C + 7],
              S[S_F1:S_F1 + 36].reshape((6, 6)), S[S_F2:S_F2 + 81].reshape((9, 9)),
              S[S_W:S_W + 81].reshape((9, 9)), w_out)
    if joint:
        joint_predict(X, S, Gv, Gz, C[C_C:C_C + 7], Qa, T)
    wp[0], wp[1], wp[2] = w_out[0], w_out[1], w_out[2]
    X[X_HP] = 1.0
    if slot >= 0:
        for i in range(X.shape[0]):
            R[slot, i] = X[i]


def _fuse(X, C, S, position, rpy):
    """One vision sample on the flat state: EKF1 with the attitude (yaw innovation wrapped), EKF2 with the
    position, both innovations formed before either update; ν, S and NIS go to S's diagnostics."""
    x1, x2 = X[X_X1:X_X1 + 6], X[X_X2:X_X2 + 9]
    D = S[S_D:S_D + 26]
    nu1, nu2 = D[0:3], D[3:6]
    x0 = X[0]  # the measurement in X's precision
    nu1[0] = cast(x0, rpy[0]) - x1[0]
    nu1[1] = cast(x0, rpy[1]) - x1[1]
    nu1[2] = wrap(cast(x0, rpy[2]) - x1[2])  # [−π, π), in X's precision
    nu2[0] = cast(x0, position[0]) - x2[6]
    nu2[1] = cast(x0, position[1]) - x2[7]
    nu2[2] = cast(x0, position[2]) - x2[8]
    D[24] = update(X[X_P1:X_P1 + 36].reshape((6, 6)), x1, X[X_E1:X_E1 + 6], 0, nu1, C[C_R1],
                   D[6:15].reshape((3, 3)), S[S_K:S_K + 18].reshape((6, 3)), S[S_A:S_A + 36].reshape((6, 6)))
    if X.shape[0] > NX:  # the "state" coupling model: EKF2 on the joint state, then EKF1's update on its error
        K1 = S[S_K1:S_K1 + 18]
        for i in range(18):
            K1[i] = S[S_K + i]
        D[25] = joint_fuse(X, C, S, nu2)
        return
    D[25] = update(X[X_P2:X_P2 + 81].reshape((9, 9)), x2, X[X_E2:X_E2 + 9], 6, nu2, C[C_R2],
                   D[15:24].reshape((3, 3)), S[S_K:S_K + 27].reshape((9, 3)), S[S_A:S_A + 81].reshape((9, 9)))


def _outputs(X, C, g, has_g, OUT):
    """The controller's estimates at the newest IMU time into OUT (layout above), as
    ``CascadeEstimator.outputs``: ω̂ = A_s (ω_m − b̂) with the newest gyro sample g[0:3] (zero before any)."""
    phi, th, psi, b0, b1, b2 = X[0], X[1], X[2], X[3], X[4], X[5]
    if has_g:
        p, q, r = omega_hat(C[C_AS:C_AS + 9].reshape((3, 3)), cast(phi, g[0]), cast(phi, g[1]), cast(phi, g[2]),
                            b0, b1, b2)
    else:
        p = q = r = b0 * like(b0, 0.0)
    sf, cf = sin(phi), cos(phi)
    ct = cos(th)
    OUT[9], OUT[10], OUT[11] = rr_inv_apply(cf, sf, ct, tan(th), p, q, r)  # η̇ = R_r⁻¹(η̂) ω̂ (E1, E27)
    v0, v1, v2 = X[X_X2], X[X_X2 + 1], X[X_X2 + 2]
    st, cp, sp = sin(th), cos(psi), sin(psi)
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
            B[k, u0 + 6 + i] = sqrt(D[6 + 4 * i])
            B[k, u0 + 9 + i] = sqrt(D[15 + 4 * i])
        B[k, u0 + 12] = D[24]
        B[k, u0 + 13] = D[25]
        B[k, u0 + 14] = 1.0


def _interval(T, has_prev, T_prev):
    """(T, the predict's T_prev) for an IMU sample T after the newest: T becomes the previous sample's T_prev
    (``has_prev``) when within 1e-9 of it (the same period up to the round-off of k·T_s); the predict's
    T_prev is the previous T, or 1.0 without one (or a zero one)."""
    if has_prev and abs(T - T_prev) < 1e-9:
        T = T_prev
    return T, (T_prev if has_prev and T_prev != 0.0 else 1.0)


def _imu_record(gyro, adr, accel, nz, i, b, drop_z, blocked, X, C, S, last, have_last, T, T_prev, R, vision,
                position, rpy, OUT, B, k, e0, H, fused, u0):
    """One control sample of the cascade whose sensor samples are the IMU's and, with ``vision``, a camera frame
    measured now, in one call: the IMU's sample (``qsim.sensors._kernels.imu_sample`` on its arguments, the
    first eight); when it gave finite readings, the predict from the previous sample ``last`` over T
    (``_imu_step``, no replay history; not before the first sample, ``have_last`` False); the frame's fusion
    (``_fuse``, ungated); the row (``_record``, with the newest sample: this one, or ``last`` when there was
    none; its true biases, ``extra``, are the IMU's before the sample stepped them). What ``Imu.measure``,
    ``CascadeEstimator.imu_values``, ``vision_values`` and ``record`` do in turn. Returns the IMU's code (0 no
    sample, 1 finite readings, 2 a non-finite one: the estimator does not take it) and its six readings."""
    extra = (b[0], b[1], b[2], b[3], b[4], b[5])
    code = imu_sample(gyro, adr, accel, nz, i, b, drop_z, blocked)
    o = B_OUT  # the sample's readings
    v = (b[o], b[o + 1], b[o + 2], b[o + 3], b[o + 4], b[o + 5])
    g, have = last, have_last
    if code == 1:
        if have_last:
            imu_step(X, C, S, last, T, T_prev, R, -1)
        g, have = v, True
    if vision:
        fuse(X, C, S, position, rpy)
    record(X, C, S, g, have, OUT, B, k, e0, extra, H, fused, u0)
    return code, v


accumulate = kernel(_accumulate)
_sandwich = kernel(_sandwich)
_all_finite = kernel(_all_finite)
_sandwich_ekf2 = kernel(_sandwich_ekf2)
sandwich, sandwich_ekf2 = _sandwich, _sandwich_ekf2
omega_hat = kernel(_omega_hat)
accel_transform = kernel(_accel_transform)
coupling_block = kernel(_coupling_block)
ekf1_model = kernel(_ekf1_model)
ekf2_model = kernel(_ekf2_model)
ekf2_cross = kernel(_ekf2_cross)
ekf1_covariance = kernel(_ekf1_covariance)
ekf2_covariance = kernel(_ekf2_covariance)
propagate = kernel(_propagate)
update = kernel(_update)
joint_predict = kernel(_joint_predict)
joint_fuse = kernel(_joint_fuse)
imu_step = kernel(_imu_step)
fuse = kernel(_fuse)
outputs = kernel(_outputs)
record = kernel(_record)
imu_record = kernel(_imu_record)
interval = kernel(_interval)
AVAILABLE = _jit_mod.AVAILABLE


def _array_types(dt):
    from numba import from_dtype, types

    return types.Array(from_dtype(np.dtype(dt)), 1, "C"), types.Array(from_dtype(np.dtype(dt)), 2, "C"), types


def imu_step_signature(dt=np.float64) -> tuple:
    """The argument types of :func:`imu_step` as the cascade calls it, state in ``dt`` (for ``qsim._jit.entry``):
    X, C, S, the sample's 6 floats, T, T_prev, the replay ring, its slot."""
    a, m, types = _array_types(dt)
    return (a, a, a, types.UniTuple(types.float64, 6), types.float64, types.float64, m, types.int64)


def imu_record_signature() -> tuple:
    """The argument types of :func:`imu_record` (float64 state; for ``qsim._jit.entry``)."""
    a, m, types = _array_types(np.float64)
    v6 = types.UniTuple(types.float64, 6)
    v3 = types.UniTuple(types.float64, 3)
    return ((a, types.int64, a, m, types.int64, a, types.float64, types.boolean)
            + (a, a, a, v6, types.boolean, types.float64, types.float64, m, types.boolean, v3, v3)
            + (a, m, types.int64, types.int64, m, types.boolean, types.int64))


def record_signature(dt=np.float64) -> tuple:
    """The argument types of :func:`record` as the cascade calls it, state in ``dt`` (the result block and the
    covariance ring in float64)."""
    a, _, types = _array_types(dt)
    v6, b2 = types.UniTuple(types.float64, 6), types.Array(types.float64, 2, "C")
    return (a, a, a, v6, types.boolean, a, b2, types.int64, types.int64, v6, b2, types.boolean, types.int64)
