"""Layout of the control law's arrays (no numba: importable by configuration code): the constants ``c`` /
the step's state ``w`` (one array in the controller's precision) and the counters ``n`` (float64)."""

import functools

# --- constants, c[0:N_CONST]
C_M, C_G = 0, 1  # m [kg], g [m/s²]
C_KT = 2  # K_t diagonal (3) [N s/m]
C_KP = 5  # I₃ + A_ξ2 A_ξ1 diagonal (3), eq. (28)
C_KD = 8  # A_ξ1 + A_ξ2 diagonal (3)
C_SMAX = 11  # sin(tilt limit)
C_FMIN = 12  # minimum lift [N]
C_I = 13  # I_x, I_y, I_z [kg m²]
C_KR = 16  # K_r diagonal (3) [N m s]
C_HIR = 19  # s_g I_r [kg m²] (sign of h, E6)
C_KA = 20  # I₃ + A_η2 A_η1 diagonal (3), eq. (38)
C_KB = 23  # A_η1 + A_η2 diagonal (3)
C_K0, C_K1, C_K2 = 26, 27, 28  # k_Ω0, k_Ω1, k_Ω2 of the rotor model
C_IKU = 29  # 1 / k_u
C_KAP = 30  # κ_i (4), eq. (43) with E17
C_ITS = 34  # 1 / T_s
C_UMIN, C_UMAX = 35, 36  # voltage limits [V]
C_I2LB, C_I4D, C_I4B = 37, 38, 39  # 1/(2 l b), 1/(4 d), 1/(4 b) of eq. (42)
C_FULL, C_FF = 40, 41  # 1.0 for the full variant; 1.0 with the reference-acceleration feed-forward
C_REACT = 42  # 1.0 for the reaction-aware yaw allocation (ControllerConfig.yaw_allocation = "reaction")
C_IRH, C_D = 43, 44  # I_r / (2 d) [s² / rad], d [N m s²/rad²], for it
C_INT = 45  # 1.0 for the integral variant (integral backstepping, Bouabdallah & Siegwart 2007)
C_KI = 46  # a₂ λ per channel (x, y, z, Ψ) (4): the integral's weight in the law [1/s³]
C_XMAX = 50  # bound on |χ| per channel (4): |a₂ λ χ| ≤ ControllerConfig.integral_limit
N_CONST = 54
# --- state of the step, after the constants
S_POS = 54  # held position-loop output: f, Φ_d, Θ_d, Ψ_d, Ψ̇_d, Ψ̈_d, tilt_limited, lift_clamped, valid
S_T = 63  # held torques T₁, T₂, T₃, valid
S_PREV = 67  # Ω_d of the previous sample (4), valid
S_INT = 72  # integral variant: χ = ∫(ξ_d − ξ) dt (3) [m s] and ∫(Ψ_d − Ψ) dt [rad s]
S_INT_N = 76  # rotor-loop samples since the last position-law run, since the last attitude-law run
S_INT_SAT = 78  # 1.0 when a motor saturated since the last position-law run, since the last attitude-law run
SIZE = 80
# --- counters n (float64): steps, tilt_limited, lift_clamped, saturated samples, saturated per motor (4)
N_STEPS, N_TILT, N_LIFT, N_SAT, N_SAT_MOTOR = 0, 1, 2, 3, 4
N_COUNT = 8


@functools.lru_cache(maxsize=4)  # once per process and dtype: building numba types costs ~1 ms per run of a campaign
def step_signature(dtype) -> tuple:
    """Argument types of ``law.step`` for constants of ``dtype`` (the inputs are float64, cast on entry)."""
    import numpy as np
    from numba import types

    f8 = types.float64
    return (types.Array(types.float32 if dtype == np.float32 else f8, 1, "C"), types.float64[::1],
            types.boolean, types.boolean) + (f8,) * 28
