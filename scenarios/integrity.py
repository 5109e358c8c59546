"""integrity: CAN frames lost (10% per frame) on the IMU and motor links, with and without the integrity gate.

With the gate the controller only gets complete measurement sets and the motor drivers only complete
commands: a set with a lost frame is skipped and the last complete one is held (``imu_held_steps``).
Without it every frame overwrites its slot as it arrives, so the IMU sample the estimator gets can mix the
gyro of one sample with the accelerometer of another, and the motor drivers mix two commands
(``link_mixed_sets``). The paper added the gate for this reason.
"""

from qsim import Scenario
from qsim.cli import main_for
from qsim.scenario_lookup import load_scenario

PATH = load_scenario("path")


def _can(loss: float, gate: bool) -> dict:
    cfg = {"preset": "can", "frame_loss_prob": loss, "integrity_gate": gate}
    return {"links.imu": cfg, "links.motors": dict(cfg), "control_delay_s": 0.002}


SCENARIO = Scenario(
    name="integrity",
    description="CAN with 10% frame loss on IMU and motor links, integrity gate on vs off",
    waypoints=PATH.waypoints,
    duration=PATH.duration,
    estimator=True,
    summary_metrics=("position_rms_m", "position_max_m", "waypoints_reached", "est_position_rms_m",
                     "est_attitude_rms_rad", "link_frames_lost", "link_stale_sets", "link_mixed_sets",
                     "imu_held_steps", "crashed", "tracking_failed"),
    variants=(
        ("no loss", _can(0.0, True)),
        ("10% loss, gate", _can(0.1, True)),
        ("10% loss, no gate", _can(0.1, False)),
    ),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
