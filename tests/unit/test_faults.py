"""Faults (issue 17): configuration, motor faults against (14)'s own closed forms, the payload's inertial
properties against the parallel-axis theorem, the pack model against its own equation, the χ² gate."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from qsim import Scenario
from qsim.faults import parse_faults
from qsim.faults.battery import LIPO_OCV, Pack, motor_constants, ocv_cell, soc_at_ocv_cell, terminal_voltage
from qsim.faults.plant import FaultyPlant, payload_inertial
from qsim.params import QuadParams
from qsim.plant import make_plant

HOVER = Scenario(name="hover", waypoints=((0.0, 0.0, 0.0, 0.0),), duration=4.0)


# -- configuration ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("key, value, words", [
    ("faults.motor.kind", "broken", ["faults.motor.kind", "'loss'", "'broken'"]),
    ("faults.motor.motor", 5, ["faults.motor.motor", "1..4", "5"]),
    ("faults.motor.factor", 1.5, ["faults.motor.factor", "fraction", "1.5"]),
    ("faults.motor.time_s", 0.0005, ["faults.motor.time_s", "whole multiple", "physics_dt"]),
    ("faults.motor.speed", 1, ["faults.motor", "unknown key", "'speed'"]),
    ("faults.rain.rate", 1, ["faults", "unknown fault", "'rain'"]),
    ("faults.battery.soc0", 0, ["faults.battery.soc0", "fraction"]),
    ("faults.payload.mass_kg", -5.0, ["faults.payload.mass_kg", "5"]),
    ("faults.payload.offset_m", [0, 1], ["faults.payload.offset_m", "3 numbers"]),
    ("faults.vision.outlier_prob", 2, ["faults.vision.outlier_prob", "probability"]),
    ("faults.threshold_m", -1, ["faults.threshold_m", "positive"]),
])
def test_bad_fault_settings_name_the_field(key, value, words):
    sc = HOVER.with_overrides({"estimator": True}) if ".vision." in key else HOVER
    with pytest.raises(ValueError) as e:
        sc.with_overrides({key: value})
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_sensor_faults_need_the_estimator_and_imbalance_needs_mujoco():
    with pytest.raises(ValueError, match="faults.imu: sensor faults need the estimator"):
        HOVER.with_overrides({"faults.imu.accel_bias_step": [0.1, 0, 0]})
    with pytest.raises(ValueError, match="faults.imbalance: expected the MuJoCo plant"):
        HOVER.with_overrides({"plant": "analytic", "faults.imbalance.offset_m": 1e-4})


def test_onsets_in_time_order():
    fc = parse_faults({"payload": {"mass_kg": 0.1, "time_s": 3}, "motor": {"time_s": 1}, "battery": {}})
    assert fc.onsets() == [(0.0, "battery"), (1.0, "motor"), (3.0, "payload")], fc.onsets()


# -- motor faults: the rotor speed obeys (14) with the faulty input ------------------------------------------
def _rotor_run(kind: str, plant: str, u_cmd: float, T: float, **fault):
    p = QuadParams()
    fc = parse_faults({"motor": {"kind": kind, "motor": 2, "time_s": 0.1, **fault}})
    events = []
    fp = FaultyPlant(make_plant(plant, p, 1e-3), fc, events, 1e-3)
    fp.reset()
    u = (p.hover_voltage, u_cmd, p.hover_voltage, u_cmd)
    omega = []
    for _ in range(int(round(T / 0.01))):
        fp.step(u, 0.01)
        omega.append(fp.state.rotor_speeds.tolist())
    return p, np.array(omega), events


def _omega_ss(r, u_eff):
    """Root of k_Ω,0 + k_Ω,1 Ω + k_Ω,2 Ω² = k_u u (eq. (14) at rest)."""
    a, b, c = r.k_omega2, r.k_omega1, r.k_omega0 - r.k_u * u_eff
    return (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)


@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
def test_loss_of_effectiveness_is_k_u_times_factor(plant):
    """Motor 2 at 0.6 k_u from 0.1 s, held at u_h: its speed settles at the root of (14) with 0.6 k_u u_h
    (rotor time constant 1/(k_Ω,1 + 2 k_Ω,2 Ω) ≈ 0.17 s; 2.9 s is 17 of them); motor 4 (same voltage) stays
    at Ω_h. MuJoCo's rotor speed is relative to the frame, whose yaw rate the unequal drag torques change: the
    tolerance 0.5 % covers it."""
    p, om, events = _rotor_run("loss", plant, QuadParams().hover_voltage, 3.0, factor=0.6)
    want = _omega_ss(p.rotor, 0.6 * p.hover_voltage)
    tol = 1e-6 if plant == "analytic" else 5e-3
    assert abs(om[-1, 1] - want) <= tol * want, (om[-1, 1], want)
    assert abs(om[-1, 3] - p.hover_speed) <= tol * p.hover_speed, (om[-1, 3], p.hover_speed)
    assert events and events[0][0] == pytest.approx(0.1) and "k_u × 0.6" in events[0][1], events


@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
def test_motor_out_spins_down_in_the_time_14_predicts(plant):
    """u = 0 from 0.1 s: dΩ/dt = −(k_Ω,0 + k_Ω,1 Ω + k_Ω,2 Ω²) until Ω = 0, so Ω reaches 0 after
    T = ∫₀^Ω_h dΩ/(k_Ω,0 + k_Ω,1 Ω + k_Ω,2 Ω²) (quadrature, independent of the plants' integrators)."""
    p, om, _ = _rotor_run("out", plant, QuadParams().hover_voltage, 1.0)
    r = p.rotor
    T, _ = quad(lambda w: 1.0 / (r.k_omega0 + r.k_omega1 * w + r.k_omega2 * w * w), 0.0, p.hover_speed)
    t = 0.01 * np.arange(1, len(om) + 1)
    stopped = t[np.nonzero(om[:, 1] <= 1e-6 * p.hover_speed)[0][0]] - 0.1
    assert abs(stopped - T) <= 0.011, (stopped, T)  # one control period of resolution


@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
def test_stuck_motor_ignores_its_command(plant):
    """Stuck at 20 V from 0.1 s while the command is 10 V: motor 2 settles at the root of (14) at 20 V,
    motor 4 (commanded 10 V, healthy) at the root at 10 V."""
    p, om, events = _rotor_run("stuck", plant, 10.0, 3.0, voltage_V=20.0)
    tol = 1e-6 if plant == "analytic" else 5e-3
    for i, u in ((1, 20.0), (3, 10.0)):
        want = _omega_ss(p.rotor, u)
        assert abs(om[-1, i] - want) <= tol * want, (i, om[-1, i], want)
    assert "stuck at 20.000 V" in events[0][1], events


def test_motor_fault_in_closed_loop_reports_onset_and_exceedance():
    """Hover, motor 2 at 0.8 k_u from 1 s: the paper's stack (no integral action) cannot hold it. The summary
    names the onset, the first exceedance of 0.1 m after it, and the crash; the event is in the recording."""
    from qsim.sim import simulate

    sc = HOVER.with_overrides({"duration": 4.0, "faults.motor.kind": "loss", "faults.motor.motor": 2,
                               "faults.motor.factor": 0.8, "faults.motor.time_s": 1.0})
    r = simulate(sc)
    m = r.metrics
    e = np.linalg.norm(r["position"] - r["ref_position"], axis=1)
    first = r["t"][np.nonzero(e > 0.1)[0][0]] - 1.0
    assert m["fault_onset_s"] == 1.0 and m["fault_exceeded_after_s"] == pytest.approx(first), m
    assert 0.0 < first < 3.0 and np.all(e[r["t"] < 1.0] < 1e-6), (first, e[r["t"] < 1.0].max())
    assert m["fault_outcome"] == "crashed" and m["crashed"], m
    assert any("fault: motor 2" in text and t == 1.0 for t, text in r.events), r.events


# -- payload: the frame's inertial properties ----------------------------------------------------------------
def test_payload_inertial_properties_parallel_axis():
    """A point mass 0.3 kg at r on a 1 kg body with I = diag(0.01, 0.02, 0.03): CoM m r/(M + m), inertia about
    the new CoM I + M m/(M + m) (|r|²E − r rᵀ) (the two-body parallel-axis form, computed independently)."""
    M, I0, dm, r = 1.0, (0.01, 0.02, 0.03), 0.3, np.array([0.1, -0.05, 0.02])
    m, c, I = payload_inertial(M, I0, dm, r)
    mu = M * dm / (M + dm)
    want = np.diag(I0) + mu * (r @ r * np.eye(3) - np.outer(r, r))
    assert m == pytest.approx(1.3) and np.allclose(c, dm * r / 1.3, atol=1e-15), (m, c)
    assert np.allclose(I, want, atol=1e-15), (I, want)


def test_payload_changes_mujoco_mass_and_keeps_state():
    """A 0 kg payload at 1 s leaves the run bit-identical (mj_setConst and the state kept exactly); a 0.28 kg
    payload (+20 %) at the CoG: in open loop at u_h MuJoCo's vertical acceleration is Newton's with the new mass,
    (b Σ Ω² − K_t,z ż)/(m + Δm) − g ≈ −g Δm/(m + Δm)."""
    from qsim.sim import simulate

    base = simulate(HOVER.with_overrides({"duration": 2.0}))
    zero = simulate(HOVER.with_overrides({"duration": 2.0, "faults.payload.mass_kg": 0.0, "faults.payload.time_s": 1.0}))
    for k in ("position", "rpy", "rotor_speeds", "u_volts"):
        assert np.array_equal(base[k], zero[k]), k
    p = QuadParams()
    fc = parse_faults({"payload": {"mass_kg": 0.28, "time_s": 0.0}})
    fp = FaultyPlant(make_plant("mujoco", p, 1e-3), fc, [], 1e-3)
    fp.reset()
    u = (p.hover_voltage,) * 4
    fp.step(u, 0.001)
    fp.step(u, 0.05)
    s = fp.state
    acc = float(fp.data.qacc[2])
    # level, rotors at Ω_h (their dynamics do not see the mass): thrust b Σ Ω² = m g, body drag −K_t,z ż
    thrust = p.rotor.b * float(np.sum(s.rotor_speeds ** 2))
    want = (thrust - p.vehicle.Kt[2] * s.velocity_W[2]) / (p.vehicle.m + 0.28) - p.vehicle.g
    assert acc == pytest.approx(want, rel=1e-6), (acc, want)
    assert want == pytest.approx(-p.vehicle.g * 0.28 / 1.68, rel=0.01), want
    assert float(fp.model.body_mass.sum()) == pytest.approx(p.vehicle.m + 0.28, rel=1e-12)
    assert s.position_W[2] < 0.0


# -- battery: the pack model's own equation ------------------------------------------------------------------
def test_motor_constants_reproduce_14():
    """k_m = k_Ω,1/k_u and R = k_m/(k_u I_r) turn (13) with L = 0 back into (14): for any u, Ω,
    (k_m i − …)/I_r with i = (u − k_m Ω)/R gives k_u u − k_Ω,1 Ω."""
    r = QuadParams().rotor
    km, R = motor_constants(r)
    for u, w in ((17.0, 440.0), (5.0, 100.0)):
        lhs = km * (u - km * w) / R / r.Ir
        assert lhs == pytest.approx(r.k_u * u - r.k_omega1 * w, rel=1e-12), (lhs, u, w)


def test_pack_terminal_voltage_and_charge():
    """Constant power 200 W from a 6S pack (R_b 0.05 Ω): every step V·I = P and V = OCV − R_b I (B1), and the
    charge drawn is Σ I dt, SoC0 − SoC = charge/C. Past the maximum power OCV²/(4 R_b) the pack sits at OCV/2."""
    from qsim.faults.config import BatteryFault

    cfg = BatteryFault(cells=6, capacity_Ah=0.5, soc0=0.9, resistance_ohm=0.05)
    pack = Pack(cfg, QuadParams().rotor)
    # a load whose power is 200 W: choose u so that u (u − k_m Ω)/R sums to 200 W over the four motors
    km, R = pack.km, pack.R
    w = 300.0
    u = (km * w + math.sqrt((km * w) ** 2 + 4 * R * 50.0)) / 2  # u² − k_m Ω u − 50 R = 0
    charge = 0.0
    for _ in range(500):
        ocv = pack.ocv()
        V = pack.draw((u,) * 4, (w,) * 4, 0.1)
        assert V * pack.current == pytest.approx(200.0, rel=1e-9), (V, pack.current)
        assert V == pytest.approx(ocv - 0.05 * pack.current, rel=1e-12), (V, ocv, pack.current)
        charge += pack.current * 0.1
    assert (0.9 - pack.soc) * 0.5 * 3600 == pytest.approx(charge, rel=1e-12)
    V, ok = terminal_voltage(20.0, 0.05, 20.0 ** 2 / (4 * 0.05) * 1.01)
    assert not ok and V == 10.0


def test_pack_gives_what_it_holds_and_no_more():
    """A 1 mAh 6S pack at 200 W: the charge drawn never exceeds soc0 · C; the step that would draw more gets what
    is left and the pack is empty (SoC 0); from then on it gives 0 V and no current."""
    from qsim.faults.config import BatteryFault

    cfg = BatteryFault(cells=6, capacity_Ah=1e-3, soc0=0.8, resistance_ohm=0.05)
    pack = Pack(cfg, QuadParams().rotor)
    km, R, w = pack.km, pack.R, 300.0
    u = (km * w + math.sqrt((km * w) ** 2 + 4 * R * 50.0)) / 2  # 200 W over the four motors
    held = 0.8 * 1e-3 * 3600
    steps = 0
    while not pack.empty:
        assert pack.draw((u,) * 4, (w,) * 4, 0.01) > 19.0  # 6 × 3.27 V empty, less R_b I
        assert pack.charge_As <= held
        steps += 1
    assert pack.charge_As == held and pack.soc == 0.0
    assert held / (200.0 / 19.0 * 0.01) < steps < held / (200.0 / 25.2 * 0.01) + 1, steps  # I = P/V, V in (19, 25.2)
    assert pack.draw((u,) * 4, (w,) * 4, 0.01) == 0.0 and pack.current == 0.0 and pack.charge_As == held
    assert 0.0 < pack.min_voltage < 6 * 3.3


def test_ocv_table_and_inverse():
    for s, v in LIPO_OCV:
        assert ocv_cell(s) == pytest.approx(v) and soc_at_ocv_cell(v) == pytest.approx(s)
    assert all(b[1] > a[1] for a, b in zip(LIPO_OCV, LIPO_OCV[1:]))


# -- rotor imbalance: the vibration MuJoCo produces -----------------------------------------------------------
@pytest.mark.parametrize("rotor", [1, 2])
def test_rotor_imbalance_vibration_is_m_e_omega_squared(rotor):
    """e = 0.2 mm on rotor 1 (spin +) or 2 (spin −) in open-loop hover: m × the frame's horizontal acceleration
    at the rotor's phase equals m_r e Ω_h² = 0.03 · 2e-4 · 441.81² = 1.1712 N (written out: the row cannot
    drift with the code) within 2 %, and the spectrum's peak is the rotor frequency 70.32 Hz within one bin."""
    from qsim.faults.vibration import imbalance_vibration

    r = imbalance_vibration(QuadParams(), 2e-4, rotor, 1.0)
    assert r["force"] == pytest.approx(1.1712, abs=2e-4), r
    assert r["amplitude"] == pytest.approx(1.1712, rel=0.02), r
    assert abs(r["peak_hz"] - 70.316) <= r["bin_hz"], r
    rows = __import__("qsim.crosscheck", fromlist=["CHECKS"]).CHECKS["rotor_imbalance"](QuadParams(), 1e-3)
    assert all(row.passed for row in rows), rows


def test_fault_events_are_warnings_in_the_recording():
    from viz.recorder import _level

    assert _level("fault: motor 2 out (0 V)") == "WARN" and _level("battery: pack voltage 17.20 V below") == "WARN"
    assert _level("waypoint 1 reached") == "INFO"


def test_payload_on_the_analytic_plant_changes_its_mass_only():
    """Analytic plant, +0.28 kg at 0: at hover speed and level, (10) gives z̈ = m g/(m + Δm) − g = −1.635 m/s²;
    an offset is refused (it needs MuJoCo)."""
    p = QuadParams()
    fp = FaultyPlant(make_plant("analytic", p, 1e-3), parse_faults({"payload": {"mass_kg": 0.28}}), [], 1e-3)
    fp.reset()
    fp.step((p.hover_voltage,) * 4, 0.001)
    zdd = float(fp._p._f(fp._p.x, fp._p._u)[5])
    v = float(fp._p.x[5])
    want = (p.vehicle.m * p.vehicle.g - p.vehicle.Kt[2] * v) / 1.68 - p.vehicle.g
    assert zdd == pytest.approx(want, rel=1e-6) and want == pytest.approx(-1.635, rel=1e-3), (zdd, want)
    with pytest.raises(ValueError, match="faults.payload.offset_m"):
        FaultyPlant(make_plant("analytic", p, 1e-3), parse_faults({"payload": {"mass_kg": 0.1, "offset_m": [0.01, 0, 0]}}),
                    [], 1e-3)


@pytest.mark.parametrize("fault", [{"faults.payload.mass_kg": 0.1, "faults.payload.offset_m": [0.02, 0.0, 0.0]},
                                   {"faults.imbalance.offset_m": 5e-4}])
def test_a_reused_plant_is_nominal_again_after_a_fault_run(fault):
    """Campaign workers reuse a plant across runs: after a payload or imbalance run, the same plant flies a
    fault-free run bit-identically to a fresh plant (the model's mass properties are put back)."""
    from qsim.sim import simulate

    sc = HOVER.with_overrides({"duration": 1.0, "waypoints": [[0.3, 0.0, 0.2, 0.0]]})
    plant = make_plant("mujoco", sc.plant_params(), 1e-3)
    simulate(sc.with_overrides({**fault, **({"faults.payload.time_s": 0.5} if "faults.payload.mass_kg" in fault else {})}),
             plant=plant)
    again = simulate(sc, plant=plant)
    fresh = simulate(sc)
    for k in ("position", "rpy", "rotor_speeds", "u_volts"):
        assert np.array_equal(again[k], fresh[k]), k
