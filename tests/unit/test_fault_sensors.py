"""Sensor faults (issue 17) against the clean sensors on the same seed, and the χ² vision gate against its
hand-computed NIS and the χ²₃ quantile."""

import math

import numpy as np
import pytest

from qsim.estimation import CascadeEstimator, EstimatorConfig
from qsim.faults import parse_faults
from qsim.faults.sensors import install_sensor_faults
from qsim.params import QuadParams
from qsim.plant import make_plant
from qsim.sensors import SensorSuite


def _polls(faults: dict | None, T: float = 4.0, vision: dict | None = None):
    plant = make_plant("analytic", QuadParams(), 1e-3)
    plant.reset(rpy=(0.0, 0.0, 0.3), body_rates=(0.0, 0.0, 0.0))
    s = plant.state
    suite = SensorSuite.from_config({"imu": {}, "vision": dict(vision or {})}, seed=3, plant=plant)
    events = []
    if faults:
        install_sensor_faults(suite, parse_faults(faults), 3, events)
    out = {"imu": [], "vision": []}
    for k in range(int(round(T / 0.01))):
        for m in suite.poll(s, k * 0.01):
            out[m.name].append(m)
    return out, events, suite


def test_imu_bias_step_shifts_readings_by_exactly_the_step():
    step_g, step_a = (0.02, 0.0, -0.01), (0.3, -0.2, 0.1)
    clean, _, _ = _polls(None)
    faulty, events, _ = _polls({"imu": {"gyro_bias_step": list(step_g), "accel_bias_step": list(step_a), "time_s": 1.5}})
    a = np.array([m.values for m in clean["imu"]])
    b = np.array([m.values for m in faulty["imu"]])
    t = np.array([m.t_measured for m in clean["imu"]])
    d = b - a
    assert np.all(d[t < 1.5 - 1e-9] == 0.0), np.abs(d[t < 1.5 - 1e-9]).max()
    assert np.allclose(d[t >= 1.5 - 1e-9], step_g + step_a, atol=1e-12, rtol=0), d[t >= 1.5 - 1e-9][:2]
    assert len(events) == 1 and events[0][0] == pytest.approx(1.5), events


def test_imu_range_saturation_clips_at_the_range():
    """At rest the accelerometer's z reads ≈ +g: a 5 m/s² range clips it to 5 exactly; a 0.01 rad/s gyro
    range clips the gyro's noise (std 0.02) where it exceeds it, and nothing else changes."""
    clean, _, _ = _polls(None)
    faulty, _, suite = _polls({"imu": {"accel_range_mps2": 5.0, "gyro_range_radps": 0.01}})
    a = np.array([m.values for m in clean["imu"]])
    b = np.array([m.values for m in faulty["imu"]])
    assert np.all(b[:, 5] == 5.0) and np.all(a[:, 5] > 9.0), (b[:3, 5], a[:3, 5])
    want = np.clip(a, [-0.01] * 3 + [-5.0] * 3, [0.01] * 3 + [5.0] * 3)
    assert np.array_equal(b, want)
    assert suite.fault_counts["imu"]["saturated"] == len(b)


def test_vision_outliers_rate_and_size():
    """p = 0.2 over 4 s at 25 Hz (100 samples): the count is binomial(100, 0.2) (±5σ = ±20); each outlier
    moves every position axis by exactly ±0.7 m and leaves the attitude alone."""
    clean, _, _ = _polls(None)
    faulty, events, suite = _polls({"vision": {"outlier_prob": 0.2, "outlier_m": 0.7}})
    a = np.array([m.values for m in clean["vision"]])
    b = np.array([m.values for m in faulty["vision"]])
    d = b - a
    hit = np.any(d != 0.0, axis=1)
    n = len(a)
    assert abs(hit.sum() - 0.2 * n) <= 5 * math.sqrt(n * 0.2 * 0.8), (hit.sum(), n)
    assert np.allclose(np.abs(d[hit, 0:3]), 0.7, atol=1e-12) and np.all(d[:, 3:6] == 0.0)
    assert suite.fault_counts["vision"]["outliers"] == hit.sum()
    assert events and "outliers p = 0.2" in events[0][1]


def test_vision_latency_spikes_arrive_late_by_the_spike():
    faulty, _, suite = _polls({"vision": {"latency_spike_prob": 0.3, "latency_spike_s": 0.08}}, vision={"latency_s": 0.02})
    lat = np.array([m.t_available - m.t_measured for m in faulty["vision"]])
    spiked = np.isclose(lat, 0.10)
    assert np.all(spiked | np.isclose(lat, 0.02)), lat
    n = len(lat)
    assert abs(spiked.sum() - 0.3 * n) <= 5 * math.sqrt(n * 0.3 * 0.7), (spiked.sum(), n)
    assert suite.fault_counts["vision"]["latency_spikes"] >= spiked.sum()  # the last ones may still be in flight


def test_chi2_gate_threshold_and_decision():
    """χ²₃(0.99) = 11.345 (tables). With Σ₀ = (0.02 m)² and R_z = (0.02 m)² on position, S = 8e-4 I: an
    innovation of 0.10 m on x has NIS 12.5 (gated), 0.09 m has 10.125 (fused)."""
    p = QuadParams()
    est = CascadeEstimator(p, EstimatorConfig.from_mapping({"vision_gate_prob": 0.99}))
    assert est.gate_threshold == pytest.approx(11.345, abs=5e-4)
    est.vision(0.0, (0.10, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert est.gated == 1 and est.vision_updates == 0
    est.vision(0.04, (0.09, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert est.gated == 1 and est.vision_updates == 1
    plain = CascadeEstimator(p, EstimatorConfig())
    plain.vision(0.0, (0.10, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert plain.vision_updates == 1 and plain.gate_threshold is None
    with pytest.raises(ValueError, match="vision_gate_prob"):
        CascadeEstimator(p, EstimatorConfig.from_mapping({"vision_gate_prob": 1.0}))
