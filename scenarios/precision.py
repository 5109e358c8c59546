"""precision: the path on the estimator in float64 and in float32 (paper Section 8: double precision was
too slow on the target), same seed. In float32 the controller and both EKFs compute in float32 end to
end; the float32 column reports its distance to the float64 run (``float64_diff_*``).
"""

from qsim import Scenario
from qsim.cli import main_for
from qsim.scenario_lookup import load_scenario

PATH = load_scenario("path")

SCENARIO = Scenario(
    name="precision",
    description="path on the estimator, controller and EKFs in float64 vs float32, same seed",
    waypoints=PATH.waypoints,
    duration=PATH.duration,
    estimator=True,
    summary_metrics=("position_rms_m", "position_max_m", "est_position_rms_m", "est_attitude_rms_rad",
                     "nees_mean_ekf1", "nees_mean_ekf2", "float64_diff_position_max_m",
                     "float64_diff_est_position_max_m", "float64_diff_u_max_V", "crashed", "wall_time_s"),
    variants=(("float64", {"precision": "float64"}), ("float32", {"precision": "float32"})),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
