"""vibration: hover at 1 m on the estimator with rotor 1's CoM off its axis by e (from the start).

MuJoCo itself produces the vibration: the eccentric rotor mass needs the centripetal force m_r e Ω² from the
hinge, so the frame shakes at the rotor frequency (Ω_h/2π = 70.3 Hz) with acceleration amplitude
m_r e Ω²/m (0.84 m/s² at e = 0.2 mm; cross-check row ``rotor_imbalance``). The IMU at p_s samples it at
100 Hz, so the accelerometer sees it aliased to 100 − 70.3 = 29.7 Hz, far above what EKF2 tracks, and unmodelled
by its white-noise R_a (σ_a = 0.01 m/s²). The summary shows what it does to the accelerometer-bias estimate
(``accel_bias_error_mps2``) and EKF2's NEES (9 when consistent). See docs/faults.md.
"""

from qsim import Scenario
from qsim.cli import main_for

SCENARIO = Scenario(
    name="vibration",
    description="hover on the estimator, rotor 1 imbalanced by e = 0, 0.05, 0.2, 0.5, 1 mm: bias estimate and NEES",
    waypoints=((0.0, 0.0, 1.0, 0.0),),
    initial_position=(0.0, 0.0, 1.0),
    duration=20.0,
    estimator=True,
    sweep_to_failure=True,
    variants=tuple((label, {"faults.imbalance.rotor": 1, "faults.imbalance.offset_m": e} if e else {})
                   for label, e in (("e = 0", 0.0), ("0.05 mm", 5e-5), ("0.2 mm", 2e-4), ("0.5 mm", 5e-4),
                                    ("1 mm", 1e-3))),
    summary_metrics=("position_rms_m", "position_max_m", "est_position_rms_m", "est_velocity_rms_mps",
                     "accel_bias_error_mps2", "nees_mean_ekf2", "nis_mean_ekf2", "nees_mean_ekf1", "crashed"),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
