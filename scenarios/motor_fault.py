"""motor_fault: hover at 1 m; at 6 s motor 2 loses effectiveness (k_u × factor), stops (0 V) or sticks.

The variants go from mild to severe (``sweep_to_failure``): the paper's backstepping stack has no integral
action, so a loss of effectiveness leaves a steady position offset (the rotor loop (40) holds the speeds by
a steady speed error, the attitude and position loops by steady errors); beyond a few percent it diverges.
Hover needs u_h/f ≤ u_max on the weak motor (all four thrusts equal): f ≥ 17.245/24 = 0.719 is the
actuator's own limit, far below what this controller survives. The summary's fault rows give the onset, the
time to the first tracking error above ``faults.threshold_m`` (0.1 m) and the outcome; the event is in the
recording. See docs/faults.md.
"""

from qsim import Scenario
from qsim.cli import main_for

_F = {"faults.motor.motor": 2, "faults.motor.time_s": 6.0}

SCENARIO = Scenario(
    name="motor_fault",
    description="hover at 1 m, motor 2 degraded at 6 s: loss of effectiveness 1-10 %, stuck at 18 V, out",
    waypoints=((0.0, 0.0, 1.0, 0.0),),
    initial_position=(0.0, 0.0, 1.0),
    duration=12.0,
    faults={"motor": {"kind": "loss", "motor": 2, "factor": 0.95, "time_s": 6.0}},
    sweep_to_failure=True,
    variants=(
        ("loss 1%", {**_F, "faults.motor.kind": "loss", "faults.motor.factor": 0.99}),
        ("loss 3%", {**_F, "faults.motor.kind": "loss", "faults.motor.factor": 0.97}),
        ("loss 5%", {**_F, "faults.motor.kind": "loss", "faults.motor.factor": 0.95}),
        ("loss 10%", {**_F, "faults.motor.kind": "loss", "faults.motor.factor": 0.90}),
        ("stuck 18 V", {**_F, "faults.motor.kind": "stuck", "faults.motor.voltage_V": 18.0}),
        ("out", {**_F, "faults.motor.kind": "out"}),
    ),
    summary_metrics=("position_rms_m", "position_max_m", "crashed", "fault_onset_s", "fault_exceeded_after_s",
                     "fault_outcome", "fault_max_error_after_m", "saturation_fraction"),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
