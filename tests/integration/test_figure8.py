"""The shipped ``figure8`` scenario on MuJoCo: an aggressive figure-eight trajectory (peak reference speed ≥ 2 m/s,
peak lateral acceleration ≥ 0.5 g) flown by backstepping and SE(3), on the true state and on the EKFs, without a
crash and within tracking bounds measured with margin; SE(3) tracks it better with its Ω_c from the jerk."""

import math

import numpy as np
import pytest

from qsim import simulate
from qsim.runner import load_scenario

G = 9.81

# position_max_m bounds [m]: about 1.7× the largest of seeds 0, 1, 2 measured (in brackets: rms, max for seed 0)
BOUNDS = {
    "backstepping": 0.15,      # 0.050, 0.085 (the same for every seed: no noise on the true state)
    "se3": 0.05,               # 0.015, 0.025
    "backstepping_ekf": 0.3,   # 0.106, 0.170 (seeds 1, 2: max 0.184, 0.175)
    "se3_ekf": 0.25,           # 0.057, 0.083 (seeds 1, 2: max 0.111, 0.154)
}


@pytest.fixture(scope="module")
def flights():
    return {label: simulate(sc, seed=0) for label, sc in load_scenario("figure8").runs()}


def test_figure8_has_the_four_flights(flights):
    assert set(flights) == set(BOUNDS)
    scs = dict(load_scenario("figure8").runs())
    assert {(s.controller, s.estimator) for s in scs.values()} == {
        ("backstepping", False), ("se3", False), ("backstepping", True), ("se3", True)}


@pytest.mark.parametrize("label", list(BOUNDS))
def test_figure8_flies(flights, label):
    r = flights[label]
    m = r.metrics
    assert not m["crashed"] and not m["tracking_failed"], m
    assert m["position_max_m"] < BOUNDS[label], (label, m["position_max_m"], m["position_rms_m"])
    assert m["waypoints_reached"] == m["waypoints_total"] == 1  # the trajectory ended (t = 11 s of 13)
    assert m["final_position_error_m"] < 0.15, m["final_position_error_m"]


@pytest.mark.parametrize("label", list(BOUNDS))
def test_figure8_reference_is_aggressive(flights, label):
    S = flights[label].series
    v, a = np.asarray(S["ref_velocity"]), np.asarray(S["ref_acceleration"])
    speed = np.linalg.norm(v, axis=1)
    lateral = np.linalg.norm(a[:, :2], axis=1)  # horizontal (the curve is level)
    moving = speed > 0.5  # the acceleration across the velocity (the turn), where the heading is defined
    normal = np.abs(v[moving, 0] * a[moving, 1] - v[moving, 1] * a[moving, 0]) / speed[moving]
    assert speed.max() >= 2.0 and lateral.max() >= 0.5 * G and normal.max() >= 0.5 * G, (
        speed.max(), lateral.max(), normal.max())
    assert abs(speed.max() - 2 * math.pi / 4.5 * math.sqrt(1.5**2 + 4 * 0.75**2)) < 0.05  # ω √(A² + 4B²)


def test_se3_tracks_the_figure8_better_with_the_jerk():
    """Ω_c from the jerk (the default) against Ω_c = (0, 0, Ψ̇_d): the jerk-less law lags the tilt (measured 0.088
    m rms against 0.015 m with these gains on the true state)."""
    sc = dict(load_scenario("figure8").runs())["se3"]
    with_jerk = simulate(sc).metrics
    without = simulate(sc.with_overrides({"controller_settings.jerk_feedforward": False})).metrics
    assert with_jerk["position_rms_m"] < 0.3 * without["position_rms_m"], (with_jerk["position_rms_m"],
                                                                           without["position_rms_m"])
