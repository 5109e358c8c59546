"""turbulence: the path in Dryden turbulence of increasing intensity, until the loop fails.

Reproduces the stack's response to continuous turbulence (MIL-F-8785C Dryden spectra, low-altitude
forms at h = 10 ft: L_u = L_v = 23.1 m, L_w = 3.05 m, σ_w = 0.51 σ_u; frozen field carried past at
1 m/s), with rotor drag and axial inflow on so the turbulence acts through the rotors as it does on a real
vehicle. σ_u = σ_v = 0 (calm), 0.25, 0.5, 1, 2, 3 m/s; the same seed gives the same gusts in every
variant's shape (one stream, scaled). The table shows tracking and estimation error against the
intensity, and the line below it the first intensity at which tracking fails.
"""

from qsim import Scenario
from qsim.cli import main_for
from qsim.scenario_lookup import load_scenario

PATH = load_scenario("path")
AERO = {"aero.rotor_drag": 1.0, "aero.axial_inflow": 1.0}

SCENARIO = Scenario(
    name="turbulence",
    description="path in Dryden turbulence σ = 0 … 3 m/s (MIL-F-8785C low altitude), rotor drag on: sweep to failure",
    waypoints=PATH.waypoints,
    duration=PATH.duration,
    estimator=True,
    sweep_to_failure=True,
    summary_metrics=("position_rms_m", "position_max_m", "max_tilt_rad", "crashed", "tracking_failed",
                     "est_position_rms_m", "nees_mean_ekf1", "nees_mean_ekf2", "max_wind_speed_mps", "max_drag_force_N",
                     "max_thrust_change_N"),
    variants=tuple((f"σ = {s:g} m/s", {**AERO, "turbulence.intensity": s}) for s in (0.0, 0.25, 0.5, 1.0, 2.0, 3.0)),
)


def main(argv=None) -> int:
    return main_for(SCENARIO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
