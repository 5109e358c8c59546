"""path: a 3-D waypoint path with yaw changes (paper Section 7, Fig. 6-7).

A 2 m square at changing height, turning +90° of yaw per leg, so the yaw leaves [0, 2π) by the end.
"""

import math

from qsim import Scenario
from qsim.cli import main_for

SCENARIO = Scenario(
    name="path",
    description="3-D square path with +90° yaw per leg, climbing and descending (Fig. 6-7)",
    waypoints=(
        (1.0, 0.0, 1.0, 0.0),
        (1.0, 2.0, 1.5, math.pi / 2),
        (-1.0, 2.0, 1.5, math.pi),
        (-1.0, 0.0, 1.0, -math.pi / 2),  # the short way round: continues to 3π/2
        (0.0, 0.0, 1.0, 0.0),            # ... and to 2π
    ),
    duration=60.0,
    estimator=True,
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
