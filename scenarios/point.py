"""point: reach one spatial point with a given yaw from hover at the origin (paper Section 7, Fig. 3-4)."""

from qsim import Scenario
from qsim.cli import main_for

SCENARIO = Scenario(
    name="point",
    description="reach (1, -0.5, 0.8) m with yaw 0.5 rad from hover at the origin (Fig. 3-4)",
    waypoints=((1.0, -0.5, 0.8, 0.5),),
    duration=30.0,
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
