"""payload: hover at 1 m; at 4 s a payload is picked up (or dropped), at the CoG or off it.

MuJoCo's frame body gets the new mass, CoM and inertia at run time (``body_mass``, ``body_ipos``,
``body_inertia``/``body_iquat``, then ``mj_setConst``); the controller keeps its nominal m = 1.4 kg. With no
integral action the position loop (28) settles where its proportional term carries the extra weight:
m (g + (1 + a_ξ1,z a_ξ2,z) e_z) = (m + Δm) g, so e_z = Δm g / (m (1 + a_ξ1,z a_ξ2,z)) = 0.336 m per 10 %
of m (a_ξ1,z = 1.6, a_ξ2,z = 1.2). A CoM offset c adds a steady moment (m + Δm) g × c the attitude loop
holds with a steady tilt. See docs/faults.md.
"""

from qsim import Scenario
from qsim.cli import main_for

_P = {"faults.payload.time_s": 4.0}

SCENARIO = Scenario(
    name="payload",
    description="hover at 1 m, payload picked up / dropped at 4 s: +10 %, +20 %, +10 % 3 cm off the CoG, −10 %",
    waypoints=((0.0, 0.0, 1.0, 0.0),),
    initial_position=(0.0, 0.0, 1.0),
    duration=14.0,
    sweep_to_failure=True,
    variants=(
        ("+0.14 kg", {**_P, "faults.payload.mass_kg": 0.14}),
        ("+0.28 kg", {**_P, "faults.payload.mass_kg": 0.28}),
        ("+0.14 kg at 3 cm", {**_P, "faults.payload.mass_kg": 0.14, "faults.payload.offset_m": [0.03, 0.0, 0.0]}),
        ("-0.14 kg", {**_P, "faults.payload.mass_kg": -0.14}),
    ),
    summary_metrics=("position_rms_m", "position_max_m", "final_position_error_m", "max_tilt_rad", "fault_onset_s",
                     "fault_exceeded_after_s", "fault_outcome", "fault_max_error_after_m", "crashed"),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
