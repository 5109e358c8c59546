"""spiral: a climbing spiral, yaw along the tangent (paper Section 7, Fig. 9)."""

import math

from qsim import Scenario
from qsim.cli import main_for

RADIUS_M, TURNS, PER_TURN, CLIMB_PER_TURN_M, Z0_M = 1.0, 2, 8, 0.5, 0.5


def spiral_waypoints():
    wps = []
    for k in range(TURNS * PER_TURN + 1):
        a = 2.0 * math.pi * k / PER_TURN
        wps.append((RADIUS_M * math.sin(a), RADIUS_M * (1.0 - math.cos(a)), Z0_M + CLIMB_PER_TURN_M * a / (2 * math.pi),
                    a))  # heading along the tangent
    return tuple(wps)


SCENARIO = Scenario(
    name="spiral",
    description=f"climbing spiral, r = {RADIUS_M} m, {TURNS} turns, +{CLIMB_PER_TURN_M} m per turn, yaw on the tangent (Fig. 9)",
    waypoints=spiral_waypoints(),
    duration=150.0,
    estimator=True,
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
