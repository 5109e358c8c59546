"""The closed loop on estimates: consistency (NEES over seeds), bias estimation in hover, latency, dropout,
the filterpy reference in the loop, determinism."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from qsim.runner import load_scenario
from qsim.scenario import Scenario
from qsim.sim import simulate

HOVER = Scenario(name="hover", waypoints=((0.0, 0.0, 0.0, 0.0),), duration=30.0, estimator=True)


@pytest.mark.slow  # 20 × 30 s of closed loop with both EKFs
def test_run_mean_nees_of_20_hover_seeds_inside_the_chi2_band_a_coarse_check_of_both_filters():
    """A coarse consistency check, named for what it can see: the mean over 20 runs of each run's time-averaged NEES
    inside a band that is conservative for correlated samples, so it catches a grossly mis-tuned filter, not a
    mis-tuning of 1.41 (the time-wise tests of the consistency campaign, with their measured power, do that:
    docs/consistency.md, "Power"). 20 seeds of 30 s hover on the analytic plant (physics step 5 ms: the plant's
    integration error does not enter the estimator, which only sees sensor samples), Table 4 noise, the true
    initial biases 0 and the initial estimate error drawn from Σ₀ (so the initial error matches the prior).
    Each seed's time-averaged NEES is at most as spread as one χ²(n) sample (time averaging only reduces
    variance), so the mean over M = 20 seeds must lie inside the two-sided 95% band χ²(M n)/M:
    EKF1 (n = 6): [4.58, 7.61]; EKF2 (n = 9): [7.22, 10.95]."""
    sc = HOVER.with_overrides({"plant": "analytic", "physics_dt": 0.005, "estimator.initial_error": "sample",
                               "sensors.imu.gyro_bias0": [0.0, 0.0, 0.0], "sensors.imu.accel_bias0": [0.0, 0.0, 0.0]})
    M = 20
    n1, n2 = [], []
    for seed in range(M):
        r = simulate(sc, seed=seed)
        assert not r.metrics["crashed"], r.metrics["crash_reason"]
        n1.append(r.metrics["nees_mean_ekf1"])
        n2.append(r.metrics["nees_mean_ekf2"])
    for name, vals, n in [("EKF1", n1, 6), ("EKF2", n2, 9)]:
        lo, hi = chi2.ppf(0.025, M * n) / M, chi2.ppf(0.975, M * n) / M
        mean = float(np.mean(vals))
        assert lo <= mean <= hi, f"{name}: mean NEES {mean:.2f} outside the 95% band [{lo:.2f}, {hi:.2f}] " \
                                 f"(per seed {np.round(vals, 2)})"


@pytest.fixture(scope="module")
def hover_constant_bias():
    """MuJoCo hover, 30 s, constant biases (walks off), Table 4 white noise; and the same noise-free."""
    sc = HOVER.with_overrides({"sensors.imu.gyro_bias_walk_std": 0.0, "sensors.imu.accel_bias_walk_std": 0.0})
    return simulate(sc, seed=3), simulate(sc.with_overrides({"noise_scale": 0.0}), seed=3)


def test_constant_biases_estimated_within_4_sigma_after_30s(hover_constant_bias):
    """With Table 4 noise, after 30 s each bias axis is within 4σ of the filter's own Σ (99.99% per axis when
    the filter is consistent): gyro σ ≈ 4.2e-4 rad/s, accelerometer σ ≈ 7e-3 m/s² (x, y; they are
    observed only through position and share the gravity leakage of the attitude error) and 6e-4 (z)."""
    S = hover_constant_bias[0].series
    eg = S["est_gyro_bias"][-1] - S["gyro_bias"][-1]
    ea = S["est_accel_bias"][-1] - S["accel_bias"][-1]
    sg, sa = S["ekf1_std"][-1, 3:6], S["ekf2_std"][-1, 3:6]
    assert np.all(np.abs(eg) < 4 * sg), f"gyro bias error {eg} rad/s vs 4σ {4 * sg}"
    assert np.all(np.abs(ea) < 4 * sa), f"accel bias error {ea} m/s² vs 4σ {4 * sa}"
    assert np.all(sg < 6e-4) and sa[2] < 1e-3, f"σ after 30 s: gyro {sg}, accel {sa}"


def test_constant_biases_converge_without_noise(hover_constant_bias):
    """Noise-free sensors (case C0 of docs/equations.md §4): after 30 s the gyro bias (0.01, −0.005, 0.008) rad/s is
    known to 1% and the accelerometer bias (0.05, −0.03, 0.04) m/s² to 5% horizontally and 1% vertically
    (the horizontal axes converge with EKF2's slow 5 s mode and through the attitude)."""
    S = hover_constant_bias[1].series
    bg, ba = S["gyro_bias"][-1], S["accel_bias"][-1]
    eg = np.abs(S["est_gyro_bias"][-1] - bg)
    ea = np.abs(S["est_accel_bias"][-1] - ba)
    assert np.all(eg < 0.01 * np.abs(bg)), f"gyro bias error {eg} vs 1% of {bg}"
    assert np.all(ea[:2] < 0.05 * np.abs(ba[:2])) and ea[2] < 0.01 * abs(ba[2]), f"accel bias error {ea} vs {ba}"
    assert hover_constant_bias[1].metrics["final_position_error_m"] < 1e-3


def test_the_filterpy_oracle_flies_the_same_trajectory():
    """``path`` (3 s, MuJoCo) flown on the built-in cascade (its compiled adapter in ``qsim.sim``) and on the
    filterpy oracle of ``tests/oracles/cascade.py`` behind the estimator seam (``estimator = NAME``, samples by
    kind): the same flight to 1e-9 m (the filters agree to ~1e-15 per step; the closed loop could only amplify that
    slowly). The oracle is independent in its covariance algebra (filterpy), its transform and coupling (numpy) and
    its step order (Python); the seam is the one any user estimator goes through."""
    from oracles.cascade import OracleEstimator
    from qsim.estimation.api import register_estimator

    sc = load_scenario("path").with_overrides({"duration": 3.0})
    assert sc.estimator is True and sc.sensor_configs()["vision"].latency_s == 0.0
    OracleEstimator.config = sc.estimator_config()
    register_estimator("filterpy-oracle", OracleEstimator)
    a = simulate(sc, seed=1)
    b = simulate(sc.with_overrides({"estimator": "filterpy-oracle"}), seed=1)
    assert b.metrics["samples_by_kind"]["pose"] > 50, b.metrics["samples_by_kind"]
    for key in ("position", "est_position", "est_rpy", "u_volts"):
        d = np.max(np.abs(a[key] - b[key]))
        assert d < 1e-9, f"{key}: the cascade and the filterpy oracle differ by {d:.2e}"


def test_vision_latency_shifts_fusion_by_whole_samples_and_replays():
    """Latency 40 ms = 4 control periods: vision samples (every 4th period at 25 Hz) are fused exactly 4 rows
    later; each is replayed over the 4 IMU samples it missed; the flight still reaches its waypoint."""
    sc = load_scenario("point").with_overrides({"estimator": True, "duration": 10.0})
    a = simulate(sc, seed=2)
    b = simulate(sc.with_overrides({"sensors.vision.latency_s": 0.04}), seed=2)
    ia = np.nonzero(a["vision_fused"] == 1)[0]
    ib = np.nonzero(b["vision_fused"] == 1)[0]
    assert np.array_equal(ib, ia[ia + 4 < len(a["t"])] + 4), f"fusion rows {ib[:5]} vs on-time {ia[:5]} + 4"
    assert b.metrics["late_vision_replayed_steps"] == 4 * len(ib)
    assert b.metrics["waypoints_reached"] == 1 and not b.metrics["crashed"]
    assert b.metrics["est_position_rms_m"] < 0.05


def test_dropout_coasts_and_recovers_within_1s():
    """Scenario `dropout` (vision lost from 20 to 22 s), 30 s: no fusion in the outage, 2 s counted lost, no
    crash, and ‖ζ̂ − ζ‖ back within 3σ (σ from before the outage) within 1 s of vision's return."""
    r = simulate(load_scenario("dropout").with_overrides({"duration": 30.0}), seed=0)
    m, S = r.metrics, r.series
    out = (S["t"] >= 20.0 - 1e-9) & (S["t"] < 22.0 - 1e-9)
    assert not np.any(S["vision_fused"][out] == 1), "vision fused during the outage"
    assert m["vision_dropout_s"] == pytest.approx(2.0), m["vision_dropout_s"]
    assert not m["crashed"], m["crash_reason"]
    assert m["dropout_recovery_s"] is not None and m["dropout_recovery_s"] <= 1.0, m["dropout_recovery_s"]
    # the position covariance grew while coasting
    k0, k1 = np.searchsorted(S["t"], [20.0, 21.99])
    assert S["ekf2_std"][k1, 6] > 2 * S["ekf2_std"][k0, 6]


def test_same_seed_same_run_other_seed_other_noise():
    sc = load_scenario("point").with_overrides({"estimator": True, "duration": 2.0})
    a, b, c = simulate(sc, seed=5), simulate(sc, seed=5), simulate(sc, seed=6)
    assert np.array_equal(a["est_position"], b["est_position"]) and np.array_equal(a["position"], b["position"])
    assert not np.array_equal(a["est_position"], c["est_position"])


def test_estimator_off_leaves_estimator_series_empty():
    r = simulate(load_scenario("point").with_overrides({"duration": 1.0}), seed=0)
    assert np.all(np.isnan(r["est_position"])) and r.metrics["nees_mean_ekf1"] is None
    assert r.metrics["est_position_rms_m"] is None


def test_innovation_diagnostics_agree_with_each_other_per_update():
    """At every vision update the series hold ν, √diag S and NIS; NIS ≥ (ν_i/σ_i)² summed over axes would
    be equality only for diagonal S, so check the weaker, exact bound NIS ≥ max_i (ν_i/σ_i)² (a Schur
    complement property of S⁻¹), and NaN between updates."""
    r = simulate(load_scenario("point").with_overrides({"estimator": True, "duration": 3.0}), seed=4)
    fused = r["vision_fused"] == 1
    for f in ("ekf1", "ekf2"):
        nu, sd, nis = r[f"{f}_innovation"][fused], r[f"{f}_innovation_std"][fused], r[f"{f}_nis"][fused]
        assert np.all(np.isfinite(nu)) and np.all(sd > 0) and np.all(np.isnan(r[f"{f}_nis"][~fused]))
        assert np.all(nis >= np.max((nu / sd) ** 2, axis=1) * (1 - 1e-9)), f
