"""battery: hover at 1 m on a small 5S LiPo pack until it can no longer hold hover.

The supply follows the pack model of ``qsim.faults.battery``: terminal voltage V = OCV(SoC) − R_b I with the
current from the motors' electrical power (the DC motor behind (14): k_m = k_Ω,1/k_u, R = k_m/(k_u I_r)),
and every motor voltage capped at V. Hover draws P_h = 4 u_h (u_h − k_m Ω_h)/R = 191.7 W; the pack holds
hover while V ≥ u_h = 17.245 V, i.e. down to OCV ≈ 17.80 V (3.56 V per cell, SoC ≈ 0.077) with
R_b = 0.05 Ω. Starting at SoC 0.5 with 0.25 Ah, the pack's own equations (quadrature of dSoC/dt at P_h)
put that at 35.80 s; the summary reports when
(``battery_hover_lost_s``), when the altitude error first exceeds 0.1 m and what followed (the vehicle sinks), and
when the pack has given all the 0.125 Ah it held (``battery_empty_s``, 42.38 s): its cut-off ends the run there.
See docs/faults.md.
"""

from qsim import Scenario
from qsim.cli import main_for

SCENARIO = Scenario(
    name="battery",
    description="hover at 1 m on a 5S 0.25 Ah pack from SoC 0.5 until the pack cannot hold hover",
    waypoints=((0.0, 0.0, 1.0, 0.0),),
    initial_position=(0.0, 0.0, 1.0),
    duration=45.0,
    faults={"battery": {"cells": 5, "capacity_Ah": 0.25, "soc0": 0.5, "resistance_ohm": 0.05}},
    summary_metrics=("position_rms_m", "position_max_m", "saturation_fraction", "battery_hover_lost_s", "battery_limited_fraction",
                     "fault_exceeded_after_s", "fault_outcome", "battery_min_voltage_V", "battery_final_soc",
                     "battery_charge_Ah", "battery_empty_s", "crashed"),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
