"""noise: the path flown on the estimator with the sensors at 0×, 1× and 3× Table 4 noise, side by side.

Every sensor noise and bias-walk std is scaled (``noise_scale``); the initial biases stay. The filters keep
their Table 4 tuning, so 3× shows what a filter tuned for the nominal sensors does with worse ones
(NEES and NIS rise above their expected 6/9 and 3). Compare tracking (position_rms_m) with estimation
(est_position_rms_m, est_attitude_rms_rad) along the columns.
"""

from qsim import Scenario
from qsim.cli import main_for
from qsim.scenario_lookup import load_scenario

PATH = load_scenario("path")

SCENARIO = Scenario(
    name="noise",
    description="path on the estimator at 0x, 1x, 3x Table 4 sensor noise: tracking and estimation errors",
    waypoints=PATH.waypoints,
    duration=PATH.duration,
    estimator=True,
    variants=(("0x", {"noise_scale": 0.0}), ("1x", {"noise_scale": 1.0}), ("3x", {"noise_scale": 3.0})),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
