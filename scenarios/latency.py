"""latency: the path over links like the paper's embedded target (Section 8), and a sweep until the loop fails.

Every path (IMU, vision and tachometers → controller, controller → motor drivers) gets the same link:
``ideal`` (direct), ``can`` (0.2 ms + U(0, 0.1 ms), 8-byte frames, integrity gate, control step 2 ms after
sampling so the frames are in), ``serial`` at a fixed 20 and 30 ms, then 40 … 120 ms. A sample therefore
reaches the motors two link delays after it was taken. The table shows the tracking error against the
latency and the line below it names the first latency at which the loop fails (crash, or the max tracking
error above 0.5 m).
"""

from qsim import Scenario
from qsim.cli import main_for
from qsim.scenario_lookup import load_scenario

PATH = load_scenario("path")
_PATHS = ("imu", "vision", "tachometer", "motors")


def _serial(latency_s: float) -> dict:
    return {f"links.{p}.latency_s": latency_s for p in _PATHS}


SCENARIO = Scenario(
    name="latency",
    description="path over ideal, CAN and serial links (20, 30 ms and a sweep to 120 ms): tracking vs latency",
    waypoints=PATH.waypoints,
    duration=PATH.duration,
    estimator=True,
    sweep_to_failure=True,  # the serial variants fail from some latency on: that is the result (exit 0)
    summary_metrics=("position_rms_m", "position_max_m", "waypoints_reached", "saturation_fraction", "crashed",
                     "tracking_failed", "est_position_rms_m", "imu_held_steps", "wall_time_s"),
    variants=(
        ("ideal", {}),
        ("can", {**{f"links.{p}": "can" for p in _PATHS}, "control_delay_s": 0.002}),
        *((f"serial {int(ms)} ms", _serial(ms / 1000)) for ms in (20, 30, 40, 60, 80, 90, 100, 120)),
    ),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
