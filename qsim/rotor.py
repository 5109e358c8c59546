"""The rotor description: one rotor from which the thrust and drag-torque coefficients b, d, the rotor-drag,
axial-inflow and translational-lift coefficients and the ground-effect radius all follow (docs/aerodynamics.md,
"The rotor").

A rotor is its radius R, blade count N and chord c (solidity σ = N c / (π R)) and its thrust and torque
coefficients C_T, C_Q in the helicopter convention (T = C_T ρ π R² (Ω R)², Q = C_Q ρ π R² (Ω R)² R), so

    b = C_T ρ π R⁴,   d = C_Q ρ π R⁵                                         (eq. (8)'s coefficients)

The vehicle's rotor (:data:`ROTOR`) is the one **geometrically similar to RotorPy's AscTec Hummingbird rotor**
(R_HB = 0.10 m, k_η = 5.57e-6 N s², the source of the rotor-drag and inflow coefficients) with Table 2's b: the
same C_T (0.01447), so R = R_HB (b / k_η)^(1/4) = 0.1333 m; C_Q then follows from Table 2's d. With 2 blades of
solidity 0.1 and a lift slope a = 5.7 /rad, blade-element momentum theory in hover (C_T = (σa/2)(θ₀/3 − λ/2),
λ = √(C_T/2), untwisted blade) needs θ₀ = 16.0° of collective (R = 0.10 m with the same b would need C_T =
0.0457 and 40.6°). From it, for similar rotors:

* rotor drag and axial inflow k_d, k_z ∝ ρ π R³ (H = C_H ρπR²(ΩR)², C_H ∝ μ = V/(ΩR)): k = k_HB (R/R_HB)³;
* translational lift k_h ∝ ρ π R² (the μ² term of C_T at fixed collective): k_h = k_h,HB (R/R_HB)²;
* the ground effect's R (Cheeseman–Bennett) is R.

The MuJoCo plant's aerodynamic options use :data:`ROTOR_RADIUS` as the default ``aero.rotor_radius``; the
coefficients follow from it by :meth:`qsim.plant.aero.AeroSettings.coefficients` (k/b ∝ 1/R, which is
k ∝ R³ here since b ∝ R⁴ at equal C_T).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["RotorDescription", "ROTOR", "ROTOR_RADIUS", "RHO", "HUMMINGBIRD"]

RHO = 1.225  # air density [kg/m³] (ISA sea level)
# RotorPy's AscTec Hummingbird rotor (rotorpy/vehicles/hummingbird_params.py): radius, thrust and torque coefficients
HUMMINGBIRD = {"radius": 0.10, "k_eta": 5.57e-6, "k_m": 1.36e-7}
LIFT_SLOPE = 5.7  # blade section lift-curve slope a [1/rad] (0.9 × 2π)


@dataclass(frozen=True)
class RotorDescription:
    """A rotor: radius R [m], blades N, chord c [m], C_T, C_Q (helicopter convention), air density ρ [kg/m³]."""

    radius: float
    blades: int
    chord: float
    C_T: float
    C_Q: float
    rho: float = RHO

    @classmethod
    def similar_to_hummingbird(cls, b: float, d: float, blades: int = 2, solidity: float = 0.1,
                               rho: float = RHO) -> "RotorDescription":
        """The rotor with thrust coefficient ``b`` geometrically similar to the Hummingbird's (its C_T), its C_Q from
        ``d``; chord from ``solidity``."""
        hb = HUMMINGBIRD
        R = hb["radius"] * (b / hb["k_eta"]) ** 0.25
        area = rho * math.pi * R**4
        return cls(radius=R, blades=blades, chord=solidity * math.pi * R / blades, C_T=b / area, C_Q=d / (area * R),
                   rho=rho)

    @property
    def solidity(self) -> float:
        """σ = N c / (π R)."""
        return self.blades * self.chord / (math.pi * self.radius)

    @property
    def b(self) -> float:
        """Thrust coefficient b = C_T ρ π R⁴ [N s²/rad²] (eq. (8))."""
        return self.C_T * self.rho * math.pi * self.radius**4

    @property
    def d(self) -> float:
        """Drag-torque coefficient d = C_Q ρ π R⁵ [N m s²/rad²] (eq. (8))."""
        return self.C_Q * self.rho * math.pi * self.radius**5

    def collective_deg(self, lift_slope: float = LIFT_SLOPE) -> float:
        """The hover collective θ₀ [deg] of an untwisted blade by blade-element momentum theory:
        C_T = (σa/2)(θ₀/3 − λ/2), λ = √(C_T/2)."""
        lam = math.sqrt(self.C_T / 2.0)
        return math.degrees(3.0 * (2.0 * self.C_T / (self.solidity * lift_slope) + lam / 2.0))

    def rotor_drag_scale(self) -> float:
        """(R/R_HB)³: the factor on RotorPy's k_d and k_z for this rotor (similar rotors, k ∝ ρπR³)."""
        return (self.radius / HUMMINGBIRD["radius"]) ** 3

    def lift_scale(self) -> float:
        """(R/R_HB)²: the factor on RotorPy's k_h (k_h ∝ ρπR²)."""
        return (self.radius / HUMMINGBIRD["radius"]) ** 2


ROTOR = RotorDescription.similar_to_hummingbird(1.759e-5, 1.759e-6)  # Table 2's b and d
ROTOR_RADIUS = ROTOR.radius  # 0.1333 m
