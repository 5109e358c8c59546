"""outliers: the path on the estimator with wild vision samples, without and with the χ² innovation gate.

From 5 s on, each vision sample is with probability p an outlier: every position axis offset by ±0.5 m
(random signs, |offset| = 0.87 m, about 40 σ_ξ). The paper's filters fuse everything; the gate
(``estimator.vision_gate_prob = 0.999``: NIS of either EKF beyond χ²₃(0.999) = 16.27 rejects the sample)
drops them and counts them (``vision_gated``). The summary shows both side by side at p = 5 % and 20 %.
See docs/faults.md.
"""

from qsim import Scenario
from qsim.cli import main_for
from qsim.scenario_lookup import load_scenario

PATH = load_scenario("path")
_O = {"faults.vision.outlier_m": 0.5, "faults.vision.time_s": 5.0}
_GATE = {"estimator.vision_gate_prob": 0.999}

SCENARIO = Scenario(
    name="outliers",
    description="path on the estimator, vision outliers (±0.5 m per axis) at 5 % and 20 %, without and with the χ² gate",
    waypoints=PATH.waypoints,
    duration=PATH.duration,
    estimator=True,
    variants=(
        ("clean", {}),
        ("clean+gate", _GATE),
        ("5%", {**_O, "faults.vision.outlier_prob": 0.05}),
        ("5%+gate", {**_O, "faults.vision.outlier_prob": 0.05, **_GATE}),
        ("20%", {**_O, "faults.vision.outlier_prob": 0.2}),
        ("20%+gate", {**_O, "faults.vision.outlier_prob": 0.2, **_GATE}),
    ),
    summary_metrics=("position_rms_m", "position_max_m", "est_position_rms_m", "nees_mean_ekf2", "nis_mean_ekf2",
                     "vision_outliers", "vision_gated", "crashed"),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
