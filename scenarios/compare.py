"""compare: the point task with the full (38) and the simplified (39) controller side by side (Fig. 5)."""

from qsim import Scenario
from qsim.cli import main_for

SCENARIO = Scenario(
    name="compare",
    description="point task, full vs simplified controller: tracking errors side by side (Fig. 5)",
    waypoints=((1.0, -0.5, 0.8, 0.5),),
    duration=30.0,
    variants=(("full", {"controller": "full"}), ("simplified", {"controller": "simplified"})),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
