"""A battery pack behind the motor drivers: open-circuit voltage OCV(SoC) and internal resistance R_b.

The pack (``faults.battery``):

    V = OCV(SoC) − R_b I,   I = P / V      ⇒   V = (OCV + √(OCV² − 4 R_b P)) / 2          (B1)
    dSoC/dt = −I / (3600 C)                                                                  (B2)

with C the capacity [Ah] and P the power the drivers draw. When OCV² < 4 R_b P the pack cannot deliver P at
any voltage; it then sits at its maximum-power point V = OCV/2 (the drivers get less than they ask for).

The pack holds soc0 · C and no more: the charge drawn never exceeds it. The step that would draw more gets only
what is left (the voltage of its start, the charge clamped: at most one plant step's draw, ≈ 0.1 A s at hover),
and the pack is then **empty**: the cells' cut-off disconnects it, V = 0 from then on (:attr:`Pack.empty`); the
run ends there (``qsim.faults.plant.FaultyPlant``: crash reason "battery empty at t = … s").

How this ties to the motor model (13)-(14) (docs/equations.md §2.4, "(13) with L = 0"): (14) is a DC motor with
k_u = k_m/(R I_r) and k_Ω,1 = k_e k_m/(R I_r). Assumptions:

* an ideal DC motor, k_e = k_m (SI units): k_m = k_Ω,1 / k_u, and R = k_m / (k_u I_r) (winding resistance);
* the armature current is i = (u − k_e Ω)/R (no inductance, as (13) with L = 0), so the motor's electrical
  power is P_i = u_i · i_i; the driver does not regenerate (P_i < 0 counts as 0);
* the drivers are ideal DC-DC converters with efficiency η: P = Σ P_i / η, and the highest voltage a driver
  can give its motor is the pack voltage: u_i ≤ V (the driver's own u_max still applies);
* P is evaluated with the held voltages and the rotor speeds at the start of each plant step (10 ms, or the
  shorter sub-steps of an acquisition window): the pack state is a zero-order hold, like the voltages.

For the paper's Table 2 set: k_m = 3.02/139.44 = 0.02166 V s/rad, R = 2.761 Ω; at hover (Ω_h = 441.8 rad/s,
u_h = 17.245 V) each motor draws 2.78 A, 47.9 W, the vehicle 191.7 W.
"""

from __future__ import annotations

import math

__all__ = ["LIPO_OCV", "ocv_cell", "Pack", "motor_constants", "motor_power", "terminal_voltage"]

# LiPo cell open-circuit voltage [V] at state of charge [0..1] (a typical 1C-rest curve; linear in between)
LIPO_OCV = ((0.0, 3.27), (0.05, 3.50), (0.10, 3.61), (0.20, 3.69), (0.30, 3.73), (0.40, 3.77), (0.50, 3.80),
            (0.60, 3.84), (0.70, 3.90), (0.80, 3.97), (0.90, 4.07), (1.0, 4.20))


def ocv_cell(soc: float) -> float:
    """Per-cell OCV at ``soc`` (clamped to [0, 1]) by linear interpolation of :data:`LIPO_OCV`."""
    s = min(1.0, max(0.0, soc))
    t = LIPO_OCV
    for i in range(1, len(t)):
        if s <= t[i][0]:
            s0, v0 = t[i - 1]
            s1, v1 = t[i]
            return v0 + (v1 - v0) * (s - s0) / (s1 - s0)
    return t[-1][1]


def soc_at_ocv_cell(v: float) -> float:
    """The inverse of :func:`ocv_cell` on its increasing table (clamped to the table's ends)."""
    t = LIPO_OCV
    if v <= t[0][1]:
        return 0.0
    for i in range(1, len(t)):
        if v <= t[i][1]:
            s0, v0 = t[i - 1]
            s1, v1 = t[i]
            return s0 + (s1 - s0) * (v - v0) / (v1 - v0)
    return 1.0


def motor_constants(rotor) -> tuple[float, float]:
    """(k_m = k_e [V s/rad], R [Ω]) of the DC motor behind (14) (see the module docstring)."""
    km = rotor.k_omega1 / rotor.k_u
    return km, km / (rotor.k_u * rotor.Ir)


def motor_power(u: float, omega: float, km: float, R: float) -> float:
    """Electrical power [W] of one motor at voltage u and speed Ω; no regeneration (≥ 0)."""
    p = u * (u - km * omega) / R
    return p if p > 0.0 else 0.0


def terminal_voltage(ocv: float, R_b: float, P: float) -> tuple[float, bool]:
    """(V, deliverable) from (B1); at P beyond the pack's maximum power OCV²/(4 R_b): (OCV/2, False)."""
    if R_b == 0.0 or P <= 0.0:
        return ocv, True
    disc = ocv * ocv - 4.0 * R_b * P
    if disc < 0.0:
        return 0.5 * ocv, False
    return 0.5 * (ocv + math.sqrt(disc)), True


class Pack:
    """The pack's state (SoC) and its terminal voltage under a power draw, stepped by :meth:`draw`."""

    def __init__(self, cfg, rotor) -> None:
        self.cfg = cfg
        self.cells = cfg.cells
        self.C_As = cfg.capacity_Ah * 3600.0
        self.R_b = cfg.resistance_ohm
        self.eta = cfg.esc_efficiency
        self.km, self.R = motor_constants(rotor)
        self.soc0 = self.soc = cfg.soc0
        self.voltage = self.cells * ocv_cell(self.soc)  # no load yet
        self.min_voltage = self.voltage  # the lowest terminal voltage while the pack delivered
        self.current = 0.0
        self.power = 0.0
        self.collapsed = False  # the draw exceeded the pack's maximum power at least once
        self.empty = False  # every charge it held has been drawn: the cut-off disconnected it (V = 0)
        self.charge_As = 0.0  # drawn so far: never more than soc0 · C

    def ocv(self) -> float:
        return self.cells * ocv_cell(self.soc)

    def draw(self, u, omega, dt: float) -> float:
        """Motors at voltages ``u`` and speeds ``omega`` for ``dt`` seconds: the terminal voltage during the
        step (B1) from the state at its start, then SoC advanced by (B2). Returns that voltage (0 once
        :attr:`empty`). The step that would draw more than is left draws what is left, and the pack is empty."""
        if self.empty:
            self.voltage = self.current = self.power = 0.0
            return 0.0
        km, R = self.km, self.R
        P = (motor_power(u[0], omega[0], km, R) + motor_power(u[1], omega[1], km, R)
             + motor_power(u[2], omega[2], km, R) + motor_power(u[3], omega[3], km, R)) / self.eta
        V, ok = terminal_voltage(self.ocv(), self.R_b, P)
        if not ok:
            self.collapsed = True
            I = V / self.R_b  # the maximum-power point: I = OCV/(2 R_b)
        else:
            I = P / V if V > 0.0 else 0.0
        q = I * dt
        left = self.soc0 * self.C_As - self.charge_As
        if q >= left:  # what is left: the pack is empty at the end of this step
            q, I = left, left / dt
            self.empty = True
            self.charge_As = self.soc0 * self.C_As
            self.soc = 0.0
        else:
            self.charge_As += q
            self.soc = max(0.0, self.soc0 - self.charge_As / self.C_As)
        self.voltage, self.current, self.power = V, I, P
        if V < self.min_voltage:
            self.min_voltage = V
        return V
