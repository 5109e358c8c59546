"""Fault scenarios (issue 17) in closed loop, against independent numbers: the pack's own equations
(quadrature), the position loop's steady state under a payload, the χ² gate against the injected outliers,
and EKF2 under rotor vibration. Short runs here; the full scenarios under ``-m slow``."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from qsim.faults.battery import motor_constants, motor_power, ocv_cell, terminal_voltage
from qsim import Scenario
from qsim.params import QuadParams
from qsim.runner import load_scenario
from qsim.sim import simulate


def _hover_lost_prediction(cells, C_Ah, soc0, R_b, p=QuadParams()):
    """When V(SoC) of (B1) at the hover power P_h falls to u_h, from dSoC/dt = −P_h/(V · 3600 C)."""
    km, R = motor_constants(p.rotor)
    Ph = 4 * motor_power(p.hover_voltage, p.hover_speed, km, R)
    V = lambda s: terminal_voltage(cells * ocv_cell(s), R_b, Ph)[0]  # noqa: E731
    s_star = brentq(lambda s: V(s) - p.hover_voltage, 0.0, soc0)
    t, _ = quad(lambda s: C_Ah * 3600 * V(s) / Ph, s_star, soc0, points=[0.05, 0.1, 0.2, 0.3, 0.4])
    return t, Ph


def test_battery_loses_hover_when_the_pack_model_says():
    """5S pack from SoC 0.12 (0.25 Ah, R_b 0.05 Ω): closed-loop hover loses the hover voltage within 0.5 %
    (+ one 10 ms step) of the quadrature of the pack equations at the hover power P_h = 191.79 W; then the
    altitude error grows past 0.1 m."""
    t_pred, Ph = _hover_lost_prediction(5, 0.25, 0.12, 0.05)
    assert Ph == pytest.approx(191.79, abs=0.01)
    sc = load_scenario("battery").with_overrides({"faults.battery.soc0": 0.12, "duration": round(t_pred + 3.0)})
    m = simulate(sc).metrics
    assert m["battery_hover_lost_s"] == pytest.approx(t_pred, rel=5e-3, abs=0.01), (m["battery_hover_lost_s"], t_pred)
    assert m["fault_exceeded_after_s"] is not None and m["fault_exceeded_after_s"] > t_pred, (m, t_pred)
    assert m["battery_limited_fraction"] > 0.0 and m["battery_min_voltage_V"] < QuadParams().hover_voltage


def _empty_prediction(cells, C_Ah, soc0, R_b, p=QuadParams()):
    """When a pack that holds hover to the end (V ≥ u_h at SoC 0) runs empty at P_h: ∫₀^soc0 3600 C V(s)/P_h ds."""
    km, R = motor_constants(p.rotor)
    Ph = 4 * motor_power(p.hover_voltage, p.hover_speed, km, R)
    V = lambda s: terminal_voltage(cells * ocv_cell(s), R_b, Ph)[0]  # noqa: E731
    assert V(0.0) > p.hover_voltage
    t, _ = quad(lambda s: C_Ah * 3600 * V(s) / Ph, 0.0, soc0, points=[0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8])
    return t


# hover at 1 m on a full 6S pack (R_b 0.05 Ω; the capacity set per test)
HOVER = Scenario(name="hover_6s", waypoints=((0.0, 0.0, 1.0, 0.0),), initial_position=(0.0, 0.0, 1.0), duration=3.0,
                 plant="analytic", faults={"battery": {"cells": 6, "resistance_ohm": 0.05}})


def test_a_pack_too_small_for_the_flight_ends_it_at_once():
    """1 nAh (6S: the empty pack's 19.6 V is above the hover voltage, so only its charge can end the flight): the
    first plant step draws all of it, the run ends at the next sample with the battery's reason, and the pack
    gave its 1 nAh and no more (it used to 'hold' for the whole run, drawing 84 million times its capacity)."""
    for plant in ("analytic", "mujoco"):
        r = simulate(HOVER.with_overrides({"plant": plant, "faults.battery.capacity_Ah": 1e-9}))
        m = r.metrics
        assert m["crashed"] and m["crash_time_s"] == 0.01 and m["battery_empty_s"] == 0.01, m
        assert m["crash_reason"].startswith("battery empty at t = 0.01 s"), m["crash_reason"]
        assert m["battery_charge_Ah"] <= 1e-9 and m["battery_final_soc"] == 0.0, m
        assert m["fault_outcome"] == "crashed" and m["tracking_failed"], m
        assert any("battery: empty" in text for _, text in r.events), r.events
        assert len(r["t"]) == 2


def test_endurance_is_the_pack_equations_and_monotone_in_capacity():
    """6S packs from full at hover (analytic plant): the pack runs empty when the quadrature of (B1)-(B2) at P_h
    says (at most 0.5 % + one 10 ms plant step later: the step that empties it ends the run, and each step draws at
    the voltage of its start), the charge drawn is the capacity,
    and the time the pack lasts never falls as the capacity grows (a pack that outlasts the run: the duration)."""
    caps = (1e-9, 0.5e-3, 1e-3, 2e-3, 3e-3, 4e-3, 6e-3, 1.0)
    lasted = []
    for C in caps:
        m = simulate(HOVER.with_overrides({"faults.battery.capacity_Ah": C})).metrics
        t = m["battery_empty_s"]
        if C < 1.0:
            t_pred = _empty_prediction(6, C, 1.0, 0.05)
            assert t_pred - 1e-9 <= t <= t_pred * 1.005 + 0.01, (C, t, t_pred)  # the step that empties it ends there
            assert m["battery_charge_Ah"] == pytest.approx(C, rel=1e-12) and m["battery_charge_Ah"] <= C
        else:
            assert t is None and not m["crashed"] and m["battery_charge_Ah"] < C, m
        lasted.append(HOVER.duration if t is None else t)
    assert lasted == sorted(lasted) and len(set(lasted)) == len(lasted), dict(zip(caps, lasted))


def test_documented_battery_scenario_runs_the_pack_empty():
    """``battery`` (45 s): hover lost at 35.80 s (the 0.5 % test above, at full length), then the vehicle sinks on
    the falling pack until every charge it held (0.125 Ah of 0.25 Ah from SoC 0.5) is drawn: the run ends there,
    with the battery's reason."""
    m = simulate(load_scenario("battery")).metrics
    t_pred, _ = _hover_lost_prediction(5, 0.25, 0.5, 0.05)
    assert m["battery_hover_lost_s"] == pytest.approx(t_pred, rel=5e-3) and abs(m["battery_hover_lost_s"] - 35.80) < 0.01
    assert m["battery_charge_Ah"] == pytest.approx(0.125, rel=1e-12) and m["battery_charge_Ah"] <= 0.125
    assert m["battery_hover_lost_s"] < m["battery_empty_s"] < 45.0, m
    assert m["crash_time_s"] == pytest.approx(m["battery_empty_s"], abs=1e-9), m
    assert m["crash_reason"].startswith(f"battery empty at t = {m['battery_empty_s']:.2f} s"), m["crash_reason"]


@pytest.mark.parametrize("dm", [0.14, -0.14])
def test_payload_steady_altitude_error_of_the_nominal_controller(dm):
    """The controller keeps m = 1.4 kg; the position loop (28) settles where m (g + (1 + a1 a2) e_z) =
    (m + Δm) g: e_z = Δm g / (m (1 + 1.6·1.2)) = ±0.3359 m (1 %: the settling tail after 8 s)."""
    sc = load_scenario("payload").with_overrides({"faults.payload.mass_kg": dm, "faults.payload.time_s": 1.0,
                                                  "duration": 10.0}, variants=())
    r = simulate(sc)
    p = QuadParams()
    want = dm * p.vehicle.g / (p.vehicle.m * (1 + 1.6 * 1.2))
    ez = float(r["ref_position"][-1, 2] - r["position"][-1, 2])
    assert ez == pytest.approx(want, rel=0.01), (ez, want)
    assert r.metrics["fault_onset_s"] == 1.0 and r.metrics["fault_outcome"] == "degraded", r.metrics
    assert any(t == 1.0 and "payload" in text for t, text in r.events), r.events


def test_gate_rejects_the_outliers_and_keeps_the_estimate():
    """Outliers p = 0.2, ±0.5 m per axis (0.87 m, ≈ 40 σ) from 2 s: every outlier has NIS ≫ χ²₃(0.999) = 16.3,
    so the gate rejects at least as many samples as were injected, and at most the injected ones plus a
    few clean ones (per clean sample both filters' false-alarm rates, ≈ 2e-3: 2 expected, ≤ 8 allowed);
    without the gate the estimate's error is several times larger."""
    base = load_scenario("outliers").with_overrides({"duration": 12.0}, variants=())
    ov = {"faults.vision.outlier_prob": 0.2, "faults.vision.outlier_m": 0.5, "faults.vision.time_s": 2.0}
    plain = simulate(base.with_overrides(ov), seed=2).metrics
    gated = simulate(base.with_overrides({**ov, "estimator.vision_gate_prob": 0.999}), seed=2).metrics
    n = gated["vision_outliers"]
    assert n == plain["vision_outliers"] and abs(n - 0.2 * 250) <= 5 * math.sqrt(250 * 0.16), n
    assert n <= gated["vision_gated"] <= n + 8, (n, gated["vision_gated"])
    assert plain["est_position_rms_m"] > 3 * gated["est_position_rms_m"], (plain["est_position_rms_m"],
                                                                            gated["est_position_rms_m"])


def test_vibration_raises_ekf2_nees():
    """Rotor 1 off by 1 mm: a 4.2 m/s² vibration at 70.3 Hz (aliased to 29.7 Hz by the 100 Hz IMU) the filters
    do not model; EKF2's NEES rises to several times its vibration-free value (≈ 8) and its accelerometer-bias
    error grows. (The vibration's own size is the cross-check row ``rotor_imbalance``.)"""
    sc = load_scenario("vibration").with_overrides({"duration": 8.0}, variants=())
    clean = simulate(sc, seed=1).metrics
    shaky = simulate(sc.with_overrides({"faults.imbalance.offset_m": 1e-3}), seed=1).metrics
    assert shaky["nees_mean_ekf2"] > 3 * clean["nees_mean_ekf2"], (shaky["nees_mean_ekf2"], clean["nees_mean_ekf2"])
    assert shaky["accel_bias_error_mps2"] > clean["accel_bias_error_mps2"], (shaky, clean)
    assert not shaky["crashed"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["motor_fault", "battery", "payload", "vibration", "outliers"])
def test_fault_scenario_full_length(name):
    """Each fault scenario at full length: its first variant flies; the scenario-specific outcome holds."""
    sc = load_scenario(name)
    ms = {label: simulate(v).metrics for label, v in sc.runs()}
    first = next(iter(ms.values()))
    if name == "battery":  # the pack runs empty before the end: that ends the run (the test above)
        t_pred, _ = _hover_lost_prediction(5, 0.25, 0.5, 0.05)
        assert first["battery_hover_lost_s"] == pytest.approx(t_pred, rel=5e-3), (first["battery_hover_lost_s"], t_pred)
        assert first["crash_reason"].startswith("battery empty"), first["crash_reason"]
    else:
        assert not first["crashed"], first
    if name == "motor_fault":
        assert ms["out"]["fault_outcome"] == "crashed" and ms["loss 1%"]["fault_outcome"] != "crashed", ms
    if name == "outliers":
        assert ms["20%+gate"]["est_position_rms_m"] < 0.5 * ms["20%"]["est_position_rms_m"], ms


def test_imu_bias_step_enters_the_recorded_truth_at_the_onset_row():
    """The true-bias series (what the NEES is computed against) carries the step from the row at the onset on
    and not before: against the clean run on the same seed (the same bias-walk draws) the difference is the
    step exactly."""
    sc = load_scenario("path").with_overrides({"duration": 3.0})
    step = (0.3, -0.1, 0.05)
    clean = simulate(sc, seed=4)
    faulty = simulate(sc.with_overrides({"faults.imu.accel_bias_step": list(step), "faults.imu.time_s": 1.5}), seed=4)
    t = clean["t"]
    d = faulty["accel_bias"] - clean["accel_bias"]
    assert np.all(d[t < 1.5 - 1e-9] == 0.0), np.abs(d[t < 1.5 - 1e-9]).max()
    assert np.allclose(d[t >= 1.5 - 1e-9], step, atol=1e-12, rtol=0), d[t >= 1.5 - 1e-9][:2]
    assert any(abs(tt - 1.5) < 1e-9 and "IMU bias step" in text for tt, text in faulty.events), faulty.events


def test_a_fly_away_is_diverged_and_a_steady_offset_degraded():
    """motor_fault: a 1 % loss of effectiveness leaves a steady 0.27 m offset (beyond the 0.1 m fault threshold,
    within tracking_fail_m = 0.5 m): degraded; a 10 % loss drifts off tens of metres: diverged."""
    runs = dict(load_scenario("motor_fault").runs())
    small, large = simulate(runs["loss 1%"]).metrics, simulate(runs["loss 10%"]).metrics
    assert small["fault_outcome"] == "degraded" and small["position_max_m"] < 0.5, small["position_max_m"]
    assert large["fault_outcome"] == "diverged" and large["position_max_m"] > 10.0, large["position_max_m"]
