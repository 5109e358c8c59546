"""ground: take-off from the floor, hover at 0.5, 0.3, 0.2 and 0.1 m, descend to the landing waypoint; ground effect
off and on, with the paper's controller and with its integral variant.

Reproduces the Cheeseman–Bennett ground effect T/T_∞ = 1/(1 − (R/4z)²) (R = 0.1333 m, the rotor description's
(qsim.rotor), clamped at z = R/2:
at most 4/3) on the MuJoCo scene's floor (models/scene.xml, z_E = 0; the vehicle rests with its CoG at
0.03 m). Near the floor the rotors give more thrust than the controller's model expects: the table shows the
extra thrust (max_thrust_change_N) and the tracking error it costs at each height, with and without the
effect. Ground contact faster than 0.5 m/s would end the run as a crash; the landing here is slow.

What each variant does: without the ground effect the paper's controller (``full``) lands (the last waypoint,
1 mm above the resting height). With the effect it has no integral action: the extra thrust is carried by its
proportional term, so it stops where (1 + a₁a₂) e_z = (T/T_∞ − 1) g, 0.135 m above the landing waypoint,
and reaches 4 of the 5 waypoints. The integral variant (``controller_settings.variant = "integral"``, integral
backstepping) integrates that error away and lands within 1 cm of the waypoint (tests/integration/
test_integral_backstepping.py).
"""

from qsim import Scenario
from qsim.cli import main_for

Z0 = 0.031  # CoG height resting on the floor (collision box half-height 0.03 m) plus 1 mm

SCENARIO = Scenario(
    name="ground",
    description="take off, hover at 0.5/0.3/0.2/0.1 m, descend to land; ground effect off/on: the paper's law stops "
                "0.14 m up with the effect, its integral variant lands",
    model="scene",
    initial_position=(0.0, 0.0, Z0),
    waypoints=(
        (0.0, 0.0, 0.5, 0.0),
        (0.0, 0.0, 0.3, 0.0),
        (0.0, 0.0, 0.2, 0.0),
        (0.0, 0.0, 0.1, 0.0),
        (0.0, 0.0, Z0, 0.0),
    ),
    duration=40.0,
    summary_metrics=("position_rms_m", "position_max_m", "final_position_error_m", "waypoints_reached", "crashed",
                     "tracking_failed", "max_thrust_change_N"),
    variants=(
        ("no ground effect", {}),
        ("ground effect", {"ground_effect": True}),
        ("ground effect, integral", {"ground_effect": True, "controller_settings.variant": "integral"}),
    ),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
