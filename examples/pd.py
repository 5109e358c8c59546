"""A cascaded PD controller for qsim, in its own module: ``qsim run point --controller examples.pd:PDController``.

Outer loop: desired acceleration a = ξ̈_d + k_p (ξ_d − ξ) + k_d (ξ̇_d − ξ̇); lift f = m (g + a_z) / (cos Φ cos Θ);
roll and pitch references from a rotated by −Ψ (small angles). Inner loop: torques T = J (ω_n² e_η − 2 ζ ω_n η̇).
qsim's RotorMixer turns f and T into motor voltages with the paper's allocation (42) and rotor law (40).
"""

import math
from dataclasses import dataclass

from qsim import ControlOutput, RotorMixer


@dataclass(frozen=True)
class PDSettings:
    kp: float = 3.0  # position stiffness [1/s²]
    kd: float = 3.0  # position damping [1/s]
    attitude_frequency: float = 10.0  # ω_n [rad/s]
    attitude_damping: float = 1.0  # ζ [-]
    tilt_limit: float = 0.5  # [rad]

    def __post_init__(self):
        for name in ("kp", "kd", "attitude_frequency", "attitude_damping", "tilt_limit"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ValueError(f"controller_settings.{name}: expected a positive number, got {v!r}")


class PDController:
    Settings = PDSettings

    def __init__(self, params, Ts, settings=None):
        self.s, v = settings or PDSettings(), params.vehicle
        self.m, self.g, self.J = v.m, v.g, (v.Ix, v.Iy, v.Iz)
        self.mixer = RotorMixer(params, Ts)

    @property
    def omega_d_prev(self):
        """Ω_d of the previous sample: the mixer's state between samples (declared, so `qsim analyze` sees it)."""
        return self.mixer.omega_d_prev

    @omega_d_prev.setter
    def omega_d_prev(self, value):
        self.mixer.omega_d_prev = None if value is None else tuple(value)

    def step(self, state, ref):
        s, (phi, th, psi) = self.s, state.rpy
        a = [ref.acc[i] + s.kp * (ref.pos[i] - state.position_W[i]) + s.kd * (ref.vel[i] - state.velocity_W[i])
             for i in range(3)]
        f = self.m * (self.g + a[2]) / max(0.5, math.cos(phi) * math.cos(th))
        c, sn = math.cos(psi), math.sin(psi)
        ax, ay = (c * a[0] + sn * a[1]) / self.g, (-sn * a[0] + c * a[1]) / self.g  # a in the yawed frame, / g
        lim = s.tilt_limit
        rpy_d = (max(-lim, min(lim, -ay)), max(-lim, min(lim, ax)), ref.yaw)
        w, z = s.attitude_frequency, s.attitude_damping
        T = [self.J[i] * (w * w * (rpy_d[i] - state.rpy[i]) - 2 * z * w * state.rpy_rate[i]) for i in range(3)]
        T[2] += self.J[2] * (2 * z * w * ref.yaw_rate)
        u, od, sat = self.mixer.mix(f, T, state.rotor_speeds)
        return ControlOutput(u, od, f, T, rpy_d, sat)
