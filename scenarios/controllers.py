"""controllers: the point task with backstepping full (38), simplified (39) and the SE(3) geometric controller
(Lee, Leok, McClamroch 2010) side by side; campaigns/controllers.py flies point, path and spiral, estimator on
and off."""

from qsim import Scenario
from qsim.cli import main_for

SCENARIO = Scenario(
    name="controllers",
    description="point task: backstepping full, simplified and SE(3) side by side",
    waypoints=((1.0, -0.5, 0.8, 0.5),),
    duration=30.0,
    variants=(("full", {"controller": "full"}), ("simplified", {"controller": "simplified"}),
              ("se3", {"controller": "se3"})),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
