"""The yaw channel near hover as a linear sampled-data system, derived by hand: an independent oracle of the
generic linearisation (``qsim.analysis``, ``qsim analyze``), which must reproduce its dominant eigenvalue
(tests/integration/test_analysis.py, test_yaw_channel.py).

The yaw loop is the only channel in which the motors' reaction torque matters: roll and pitch come from
thrust differences, yaw from drag-torque differences, and the drag torque's coefficient d is small.
This module builds the linearised closed loop of one control period exactly as the simulated vehicle
has it and returns its transition matrix, so its eigenvalues predict stability (and the per-sample
growth ratio of an unstable run) for a given (d, gains, T_s, rotor law).

The model (derivation; symbols of Table 2, s = (+1, −1, +1, −1) the spin signs, docs/equations.md §0.1):

* Differential rotor mode near hover: Ω_i = Ω_h − s_i δ, u_i = u_h − s_i δu (rotors 2 and 4 faster for
  δ > 0). The common mode (lift) and the roll/pitch modes do not enter the yaw balance to first order.
* Frame and rotors (the MJCF of ``models/quadrotor.xml``: four hinged rotor bodies of spin inertia I_r on
  a frame; I_z is the whole vehicle's inertia about z_B). Angular momentum about z: I_z ψ̇ + I_r Σ s_i Ω_i.
  External torque: the air's drag on each rotor, −s_i d Ω_i², and the body friction −K_r,z ψ̇:

      I_z ψ̈ − 4 I_r δ̇ = 8 d Ω_h δ − K_r,z ψ̇                                        (a)

  Each rotor about its own axis (motor torque I_r(k_u u − k_Ω0 − k_Ω1 Ω − k_Ω2 Ω²) + dΩ² minus the drag
  dΩ², as ``MujocoPlant`` applies them; Ω is the speed relative to the frame, eq. (14)):

      I_r (Ω̇_i + s_i ψ̈) = I_r (k_u u_i − k_Ω0 − k_Ω1 Ω_i − k_Ω2 Ω_i²)   ⇒   δ̇ = ψ̈ + k_u δu − a δ,
      a = k_Ω1 + 2 k_Ω2 Ω_h = 1/τ_m                                                   (b)

  Together: (I_z − 4 I_r) ψ̈ = (8 d Ω_h − 4 I_r a) δ + 4 I_r k_u δu − K_r,z ψ̇. The voltage-to-yaw-torque
  transfer is 4 k_u (I_r s + 2 d Ω_h)/(s + a): minimum phase, the reaction acts *with* the drag.
* Controller, one sample every T_s on the true state (the ``full`` variant at hover): the attitude law
  (38) for yaw, T₃ = I_z(−k_a ψ − k_b ψ̇) + K_r,z ψ̇ with k_a = 1 + a_η1 a_η2, k_b = a_η1 + a_η2; the
  allocation (42) linearised, δ_d = D / (8 d Ω_h), where D is the yaw torque the drag is asked for; the
  rotor law (40) solved (E17), linearised: δu = [δ̇_d + a δ + κ (δ_d − δ)] / k_u with the backward
  difference δ̇_d = (δ_d,k − δ_d,k−1)/T_s. The voltages are held over the period.

  ``law="paper"``: D = T₃ (the paper's allocation). Through (a) the rotors' acceleration δ̇_d adds a
  reaction 4 I_r δ̇_d = c (T₃,k − T₃,k−1)/T_s with c = I_r / (2 d Ω_h): a delayed feedback of the frame's
  acceleration (T₃ contains −I_z k_b ψ̇) with gain ≈ c k_b I_z/(I_z − 4 I_r) per sample. For the
  ``coherent`` d (c ≈ 0.23 s) that gain is far above 1 and the loop diverges as an alternating sequence
  (eigenvalue ≈ −3); for the ``paper`` d (c ≈ 0.036 s) it is stable.

  ``law="reaction"`` (:attr:`ControllerConfig.yaw_allocation`): the allocation counts the reaction in the
  yaw balance, D_k + c (D_k − D_k−1)/T_s = T₃,k, so D_k = (T₃,k + (c/T_s) D_k−1)/(1 + c/T_s): the drag is
  asked for the low-passed torque and the rotors' acceleration supplies the rest at once.

The plant part is discretised over one period either exactly (zero-order hold, ``substeps=0``) or with
the semi-implicit Euler steps MuJoCo takes (``substeps`` = T_s / physics step; velocities first, then
positions), which is what a MuJoCo run shows to the last digits.
"""

from __future__ import annotations

import math

import numpy as np

from qsim.params import QuadParams

__all__ = ["YAW_LAWS", "yaw_channel_matrix", "dominant_eigenvalue", "reaction_time_constant"]

YAW_LAWS = ("paper", "reaction")


def reaction_time_constant(params: QuadParams) -> float:
    """c = I_r / (2 d Ω_h) [s]: the ratio of the yaw reaction torque per rotor acceleration to the drag
    torque per rotor speed near hover (≈ 0.036 s for ``paper``, 0.23 s for ``coherent``)."""
    r = params.rotor
    return r.Ir / (2.0 * r.d * params.hover_speed)


def yaw_channel_matrix(params: QuadParams, *, yaw_gains: tuple[float, float] = (12.0, 8.0),
                       rotor_gains: tuple[float, float] = (0.04, 0.016), Ts: float = 0.01,
                       law: str = "paper", substeps: int = 10) -> np.ndarray:
    """Transition matrix (4, 4) of the linearised yaw channel over one control period.

    State (at a control sample, before the command): (ψ [rad], ψ̇ [rad/s], δ [rad/s], z [-]) with δ the
    differential rotor-speed deviation and z the controller's memory: δ_d of the previous sample for
    ``law="paper"``, the previous drag-torque demand D / (8 d Ω_h) for ``"reaction"`` (the same thing
    for ``paper``, where D = T₃). ``yaw_gains`` = (a_η1, a_η2) of Table 3 for Ψ; ``rotor_gains`` =
    (a_m1, a_m2); ``substeps`` = 0 for the exact zero-order hold, else the number of semi-implicit
    Euler physics steps per period (10 for 1 ms steps in a 10 ms period).
    """
    if law not in YAW_LAWS:
        raise ValueError(f"law: expected one of {', '.join(YAW_LAWS)}, got {law!r}")
    v, r = params.vehicle, params.rotor
    Iz, krz, Ir, d, ku = v.Iz, v.Kr[2], r.Ir, r.d, r.k_u
    Wh = params.hover_speed
    a = r.k_omega1 + 2.0 * r.k_omega2 * Wh  # linearised motor pole 1/τ_m, eq. (14)
    a1, a2 = yaw_gains
    ka, kb = 1.0 + a1 * a2, a1 + a2  # eq. (38)
    m1, m2 = rotor_gains
    kappa = (1.0 + m1 * m2) / (1.0 + m1 + m2)  # E17
    G = 8.0 * d * Wh  # yaw drag torque per unit δ [N m s/rad]
    c = Ir / (2.0 * d * Wh)

    # controller: command δu and the new memory z' as linear functions of the sampled state x = (ψ, ψ̇, δ, z)
    T3 = np.array([-Iz * ka, -Iz * kb + krz, 0.0, 0.0])  # eq. (38), yaw row at hover
    if law == "paper":
        delta_d = T3 / G
    else:  # D_k = (T3 + (c/Ts) D_k-1) / (1 + c/Ts), z = D / G
        beta = c / Ts
        delta_d = (T3 / G + beta * np.array([0.0, 0.0, 0.0, 1.0])) / (1.0 + beta)
    z_prev = np.array([0.0, 0.0, 0.0, 1.0])
    e_delta = np.array([0.0, 0.0, 1.0, 0.0])
    du = ((delta_d - z_prev) / Ts + a * e_delta + kappa * (delta_d - e_delta)) / ku  # eq. (40) solved

    # plant: ẋ_p = F x_p + g δu with x_p = (ψ, ψ̇, δ); from (a) and (b)
    Jf = Iz - 4.0 * Ir  # frame without the rotors' spin inertia
    F = np.zeros((3, 3))
    F[0, 1] = 1.0
    F[1, 1] = -krz / Jf
    F[1, 2] = (G - 4.0 * Ir * a) / Jf
    gvec = np.array([0.0, 4.0 * Ir * ku / Jf, 0.0])
    F[2] = F[1] + np.array([0.0, 0.0, -a])
    gvec[2] = gvec[1] + ku
    if substeps == 0:
        from scipy.linalg import expm

        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = F * Ts, gvec * Ts
        E = expm(M)
        Ad, Bd = E[:3, :3], E[:3, 3]
    else:  # semi-implicit Euler: velocities (ψ̇, δ) first, then ψ with the new ψ̇
        h = Ts / substeps
        Ad, Bd = np.eye(3), np.zeros(3)
        for _ in range(substeps):
            acc_A, acc_B = F[1:] @ Ad, F[1:] @ Bd + gvec[1:]
            Ad, Bd = Ad.copy(), Bd.copy()
            Ad[1:] += h * acc_A
            Bd[1:] += h * acc_B
            Ad[0] += h * Ad[1]
            Bd[0] += h * Bd[1]
    A = np.zeros((4, 4))
    A[:3, :3] = Ad
    A[:3] += np.outer(Bd, du)
    A[3] = delta_d
    return A


def dominant_eigenvalue(params: QuadParams, **kwargs) -> complex:
    """The eigenvalue of largest modulus of :func:`yaw_channel_matrix` (stable when its modulus < 1)."""
    ev = np.linalg.eigvals(yaw_channel_matrix(params, **kwargs))
    return complex(ev[np.argmax(np.abs(ev))])
