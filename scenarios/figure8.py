"""figure8: an aggressive Lissajous figure-eight flown on a flat-output trajectory, backstepping and SE(3), on the
true state and on the EKFs (the trajectory guidance block, docs/scenarios.md "Trajectories").

ξ(θ) = ξ₀ + (A sin θ, B sin 2θ, 0) with A = 1.5 m, B = 0.75 m, one lap per 4.5 s (ω = 1.40 rad/s), two laps, the
phase ramped in and out over 2 s: peak reference speed ω √(A² + 4B²) = 2.96 m/s (at the crossing), peak lateral
acceleration 4Bω² = 5.85 m/s² ≈ 0.6 g (at the lobes' tips). The controllers get the exact derivatives (SE(3) its
desired body rate from the jerk).
"""

from qsim import Scenario
from qsim.cli import main_for

AMPLITUDE_M, PERIOD_S, LAPS, RAMP_S, Z0_M = (1.5, 0.75), 4.5, 2, 2.0, 1.0

# Stiffer than the defaults (the paper's Table 3 gains and SE(3)'s 10 rad/s attitude loop lag a 0.6 g figure-eight by
# tens of cm): measured in docs/scenarios.md "Trajectories"
BACKSTEPPING = {"controller": "backstepping", "controller_settings.gains.A_xi1": [4.0, 4.0, 4.0],
                "controller_settings.gains.A_xi2": [4.0, 4.0, 4.0], "controller_settings.gains.A_eta1": [20.0, 20.0, 12.0],
                "controller_settings.gains.A_eta2": [15.0, 15.0, 8.0]}
SE3 = {"controller": "se3", "controller_settings.attitude_frequency": [20.0, 20.0, 10.0],
       "controller_settings.attitude_damping": 0.7}

SCENARIO = Scenario(
    name="figure8",
    description=f"aggressive figure-eight trajectory ({AMPLITUDE_M[0]} x {AMPLITUDE_M[1]} m, {PERIOD_S} s per lap, "
                f"3 m/s, 0.6 g): backstepping and SE(3), true state and EKFs",
    waypoints=((0.0, 0.0, Z0_M, 0.0),),  # the curve starts and ends here (the summary's final error)
    initial_position=(0.0, 0.0, Z0_M),
    duration=13.0,
    tilt_limit_deg=45.0,  # the lobes need 31° of tilt, the transients more (backstepping's roll/pitch limit)
    trajectory={"kind": "lissajous", "amplitude": list(AMPLITUDE_M), "period": PERIOD_S, "laps": LAPS,
                "ramp_s": RAMP_S},
    variants=(("backstepping", {**BACKSTEPPING, "estimator": False}),
              ("se3", {**SE3, "estimator": False}),
              ("backstepping_ekf", {**BACKSTEPPING, "estimator": True}),
              ("se3_ekf", {**SE3, "estimator": True})),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
