"""dropout: the path on the estimator with the vision system lost for 2 s mid-path (20 s to 22 s).

Both filters coast on the IMU (predict only; their covariances grow), the vehicle keeps flying on the
drifting estimate, and when vision returns the estimate is pulled back. The summary's
``dropout_recovery_s`` is the time from vision's return until ‖ζ̂ − ζ‖ is back within 3σ (σ of the
2 s before the outage); ``vision_dropout_s`` counts the lost vision time.
"""

from qsim import Scenario
from qsim.cli import main_for
from qsim.scenario_lookup import load_scenario

PATH = load_scenario("path")

SCENARIO = Scenario(
    name="dropout",
    description="path on the estimator, vision lost from 20 s to 22 s: coast, no crash, recovery",
    waypoints=PATH.waypoints,
    duration=PATH.duration,
    estimator=True,
    sensors={"vision": {"outages": [(20.0, 22.0)]}},
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
