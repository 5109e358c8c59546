"""wind: the path in a steady wind with a 1 − cos gust on the way, with and without rotor drag.

Reproduces what eq. (10)'s stack does in moving air: the body drag −K_t R_tᵀ(ζ̇ − w) acts on the
air-relative velocity (qsim.plant.aero), so a steady wind is a constant force the backstepping law has no
integral action against (a steady offset ≈ force / position stiffness), and a gust a transient on top. Rotor
drag (k_d Ω per rotor, RotorPy's coefficient scaled to this rotor) makes the same wind push ~6.0× harder
(4 k_d Ω_h = 0.50 N s/m against K_t = 0.1 N s/m). The table compares calm air, the steady wind, the wind with
the gust (2 m/s across the path at t = 15 s, 4 m long), and the same with rotor drag.
"""

from qsim import Scenario
from qsim.cli import main_for
from qsim.scenario_lookup import load_scenario

PATH = load_scenario("path")
STEADY = {"wind.speed": [1.0, 0.5, 0.0]}
GUST = {**STEADY, "wind.gust.amplitude": 2.0, "wind.gust.direction": [0.0, 1.0, 0.0], "wind.gust.length": 4.0,
        "wind.gust.onset": 15.0}

SCENARIO = Scenario(
    name="wind",
    description="path in a steady 1.1 m/s wind with a 2 m/s 1−cos gust at 15 s; body drag, then rotor drag",
    waypoints=PATH.waypoints,
    duration=PATH.duration,
    estimator=True,
    summary_metrics=("position_rms_m", "position_max_m", "final_position_error_m", "max_tilt_rad", "crashed",
                     "tracking_failed", "est_position_rms_m", "nees_mean_ekf2", "max_wind_speed_mps",
                     "max_airspeed_mps", "max_drag_force_N"),
    variants=(
        ("calm", {}),
        ("steady wind", STEADY),
        ("wind + gust", GUST),
        ("wind + gust, rotor drag", {**GUST, "aero.rotor_drag": 1.0, "aero.axial_inflow": 1.0}),
    ),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
