"""Aerodynamic options beyond eq. (10) (qsim.plant.aero): settings, wind field, closed forms, determinism."""

import math

import numpy as np
import pytest

from qsim import Scenario
from qsim.plant.aero import (AeroSettings, WindField, dryden_lengths, dryden_psd, dryden_sigma_ratio, gust_profile,
                             ground_effect_ratio)

BASE = Scenario(name="t", waypoints=((0.0, 0.0, 0.0, 0.0),), duration=1.0)


def test_everything_is_off_by_default():
    s = BASE.aero_settings()
    assert not s.active and not s.has_wind, f"default settings are active: {s}"
    assert "wind" not in BASE.to_dict() and "ground_effect" not in BASE.to_dict(), "unset options leak into to_dict"
    zero = BASE.with_overrides({"wind.speed": [0, 0, 0], "aero.rotor_drag": 0, "turbulence.intensity": 0.0})
    assert not zero.aero_settings().active, "explicit zero magnitudes must leave the plant on eq. (10)"


@pytest.mark.parametrize("key, value, text", [
    ("wind.speed", [1, 2], "wind.speed: expected 3 numbers"),
    ("wind.speed", [100, 0, 0], "wind.speed[0]: expected a number in [-50, 50]"),
    ("wind.gust.length", 0, "wind.gust.length: expected a number in (0, 10000]"),
    ("wind.gust.onset", "soon", "wind.gust.onset: expected a number"),
    ("wind.typo", 1, "wind: unknown key 'typo'"),
    ("turbulence.intensity", -1, "turbulence.intensity: expected a number in [0, 20]"),
    ("aero.rotor_drag", -0.5, "aero.rotor_drag: expected a number in [0, 100]"),
    ("aero.rotor_radius", 0, "aero.rotor_radius: expected a number in (0, 1]"),
    ("ground_effect", True, "ground_effect: expected model = 'scene'"),
    ("ground_effect", "yes", "ground_effect: expected true or false"),
])
def test_bad_settings_name_the_field(key, value, text):
    with pytest.raises(ValueError) as exc:
        BASE.with_overrides({key: value})
    msg = str(exc.value)
    assert text in msg and "\n" not in msg, f"--set {key}={value!r}: got {msg!r}, expected it to contain {text!r}"


def test_analytic_plant_refuses_the_options():
    with pytest.raises(ValueError, match="expected plant = 'mujoco'"):
        BASE.with_overrides({"plant": "analytic", "wind.speed": [1, 0, 0]})


def test_nested_and_dotted_keys_agree():
    a = BASE.with_overrides({"wind.gust.amplitude": 1.5, "wind.gust.length": 3.0, "wind.gust.onset": 0.5}).aero_settings()
    b = Scenario(name="t", waypoints=((0, 0, 0, 0),), duration=1.0,
                 wind={"gust": {"amplitude": 1.5, "length": 3.0, "onset": 0.5}}).aero_settings()
    assert a == b, f"{a} != {b}"


def test_coefficients_scaled_from_rotorpy():
    # k_d = b (k_d/k_η)_HB (R_HB/R) at the rotor description's R = 0.1333 m, = k_d,HB (R/R_HB)³ for the similar rotor:
    # 1.19e-4 × (1.759e-5/5.57e-6)^(3/4) = 2.8191e-4; at R = 0.10 m 3.7580e-4; half the radius doubles it
    kd, kz = BASE.with_overrides({"aero.rotor_drag": 1, "aero.axial_inflow": 1}).aero_settings().coefficients(1.759e-5)
    assert kd == pytest.approx(1.19e-4 * (1.759e-5 / 5.57e-6) ** 0.75, rel=1e-12), f"k_d = {kd}"
    assert kz == pytest.approx(2.32e-4 * (1.759e-5 / 5.57e-6) ** 0.75, rel=1e-12), f"k_z = {kz}"
    kd1, kz1 = BASE.with_overrides({"aero.rotor_drag": 1, "aero.axial_inflow": 1, "aero.rotor_radius": 0.1}
                                   ).aero_settings().coefficients(1.759e-5)
    assert kd1 == pytest.approx(3.75804e-4, rel=1e-5) and kz1 == pytest.approx(7.32654e-4, rel=1e-5), (kd1, kz1)
    kd2, _ = BASE.with_overrides({"aero.rotor_drag": 2, "aero.rotor_radius": 0.05}).aero_settings().coefficients(1.759e-5)
    assert kd2 == pytest.approx(4 * 3.75804e-4, rel=1e-5), f"multiplier 2 at half of 0.10 m: k_d = {kd2}"


def test_rotor_description_reproduces_b_and_d():
    """qsim.rotor: the rotor similar to the Hummingbird's (its C_T = k_η/(ρπR_HB⁴) = 0.014473) with Table 2's b has
    R = 0.10 (b/k_η)^(1/4) = 0.13331 m; b = C_T ρπR⁴ and d = C_Q ρπR⁵ give back Table 2's b and d; 2 blades of
    solidity 0.1 need θ₀ = 16.0° of collective in hover by BEMT (40.6° at R = 0.10 m with the same b); the
    default aero.rotor_radius is R."""
    import math

    from qsim.params import QuadParams
    from qsim.rotor import HUMMINGBIRD, ROTOR, RotorDescription

    p = QuadParams()
    assert ROTOR.b == pytest.approx(p.rotor.b, rel=1e-14) and ROTOR.d == pytest.approx(p.rotor.d, rel=1e-14)
    assert ROTOR.radius == pytest.approx(0.133307, abs=1e-6)
    assert ROTOR.C_T == pytest.approx(HUMMINGBIRD["k_eta"] / (1.225 * math.pi * 0.1**4), rel=1e-12)
    assert ROTOR.solidity == pytest.approx(0.1) and ROTOR.collective_deg() == pytest.approx(16.04, abs=0.01)
    at_10 = RotorDescription(0.1, 2, 0.1 * math.pi * 0.1 / 2, p.rotor.b / (1.225 * math.pi * 1e-4), 0.0)
    assert at_10.C_T == pytest.approx(0.0457, abs=1e-4) and at_10.collective_deg() == pytest.approx(40.56, abs=0.01)
    assert BASE.aero_settings().rotor_radius == ROTOR.radius
    coherent = RotorDescription.similar_to_hummingbird(p.rotor.b, p.rotor.Ir * p.rotor.k_omega2)
    assert coherent.d == pytest.approx(p.rotor.Ir * p.rotor.k_omega2, rel=1e-14) and coherent.radius == ROTOR.radius


def test_translational_lift_coefficient_scales_with_the_disc_area():
    """k_h = k_h,HB (R/R_HB)² (blade-element μ² term at fixed collective): 6.024e-3 kg/m at the rotor description's
    R = 0.1333 m, 3.39e-3 at 0.10 m, a quarter of that at 0.05 m; off (0) by default, and switching it on makes the
    aerodynamics active."""
    off = BASE.aero_settings()
    assert off.lift_coefficient() == 0.0 and not off.active
    on = BASE.with_overrides({"aero.translational_lift": 1}).aero_settings()
    assert on.active and on.lift_coefficient() == pytest.approx(3.39e-3 * (1.759e-5 / 5.57e-6) ** 0.5, rel=1e-12)
    hb = BASE.with_overrides({"aero.translational_lift": 1, "aero.rotor_radius": 0.1}).aero_settings()
    assert hb.lift_coefficient() == pytest.approx(3.39e-3, rel=1e-12)
    half = BASE.with_overrides({"aero.translational_lift": 2, "aero.rotor_radius": 0.05}).aero_settings()
    assert half.lift_coefficient() == pytest.approx(2 * 3.39e-3 / 4, rel=1e-12)
    own = BASE.with_overrides({"aero.translational_lift": 1, "aero.k_h": 1e-3}).aero_settings()
    assert own.lift_coefficient() == 1e-3


def test_low_altitude_dryden_numbers():
    # MIL-F-8785C at h = 10 ft: L_u = 10/(0.177 + 0.00823)^1.2 ft = 75.64 ft = 23.05 m; L_w = h; σ_w/σ_u = 0.1852^0.4
    Lu, Lv, Lw = dryden_lengths(3.048)
    assert Lu == pytest.approx(23.055, abs=0.005) and Lv == Lu, f"L_u = {Lu}, L_v = {Lv}"
    assert Lw == pytest.approx(3.048), f"L_w = {Lw}"
    assert dryden_sigma_ratio(3.048) == pytest.approx(0.5094, abs=1e-4), dryden_sigma_ratio(3.048)


def test_dryden_psd_integrates_to_the_variance():
    f = np.geomspace(1e-6, 1e4, 400001)
    for lon in (True, False):
        S = dryden_psd(f, 0.7, 4.0, 2.0, lon)
        var = float(np.sum(0.5 * (S[1:] + S[:-1]) * np.diff(f)))
        assert var == pytest.approx(0.49, rel=2e-3), f"∫S df = {var} (longitudinal={lon}), expected σ² = 0.49"


def test_gust_shape():
    A, L, t0, V = 2.0, 4.0, 1.0, 2.0  # lasts L/V = 2 s, peaks at t0 + 1 s
    g = gust_profile([0.99, 1.0, 1.5, 2.0, 3.0, 3.01], A, L, t0, V)
    expected = [0.0, 0.0, 1.0, 2.0, 0.0, 0.0]
    assert np.allclose(g, expected, atol=1e-12), f"gust {g}, expected {expected}"


def test_gust_in_the_wind_field():
    s = BASE.with_overrides({"wind.speed": [1, 0, 0], "wind.gust.amplitude": 3.0, "wind.gust.direction": [0, 2, 0],
                             "wind.gust.length": 2.0, "wind.gust.onset": 0.5}).aero_settings()
    W = WindField(s, 0.01, seed=0).block(300)
    peak = int(np.argmax(W[:, 1]))
    # V_c = max(|w|, 1) = 1 m/s: the gust lasts 2 s and peaks 1 s after its onset
    assert peak == 150 and W[peak, 1] == pytest.approx(3.0), f"peak {W[peak, 1]} at sample {peak}"
    assert np.all(W[:, 0] == 1.0) and np.all(W[:, 2] == 0.0), "the gust must act along its direction only"


def test_same_seed_same_wind_any_split():
    s = BASE.with_overrides({"turbulence.intensity": 0.5, "wind.gust.amplitude": 1.0, "wind.gust.onset": 0.5}).aero_settings()
    a = WindField(s, 1e-3, seed=3).block(3000)
    wf = WindField(s, 1e-3, seed=3)
    b = np.concatenate([wf.block(1), wf.block(999), wf.block(2000)])
    wf.reset()
    c = wf.block(3000)
    d = WindField(s, 1e-3, seed=4).block(3000)
    assert np.array_equal(a, b) and np.array_equal(a, c), f"max diff {np.max(np.abs(a - b))}, after reset {np.max(np.abs(a - c))}"
    assert np.min(np.max(np.abs(a - d), axis=0)) > 0.05, "another seed must give another turbulence"


def test_dryden_check_detects_a_wrong_spectrum():
    """The Welch band check must fail for a spectrum with a 30 % longer length scale (its power)."""
    from qsim.crosscheck_aero import _welch_bands

    s = AeroSettings.from_tables({"convection_speed": 5.0}, {"sigma": [1, 1, 1], "length": [5, 5, 2]}, {}, False)
    x = WindField(s, 0.01, seed=1).block(2**18)
    good, _ = _welch_bands(x[:, 1], 100.0, lambda f: dryden_psd(f, 1.0, 5.0, 5.0, False), 0.05, 5.0, 4096)
    bad, _ = _welch_bands(x[:, 1], 100.0, lambda f: dryden_psd(f, 1.0, 6.5, 5.0, False), 0.05, 5.0, 4096)
    assert good <= 1.0 < bad, f"band score for the right spectrum {good:.3f} (≤ 1), for L × 1.3 {bad:.3f} (> 1)"


def test_ground_effect_closed_form():
    assert ground_effect_ratio(0.15, 0.1) == pytest.approx(36.0 / 35.0, rel=1e-14)
    assert ground_effect_ratio(0.05, 0.1) == pytest.approx(4.0 / 3.0, rel=1e-14)
    assert ground_effect_ratio(0.0, 0.1) == pytest.approx(4.0 / 3.0, rel=1e-14), "below R/2 the ratio is clamped"
    assert ground_effect_ratio(10.0, 0.1) == pytest.approx(1.0, abs=1e-5)


def test_closed_loop_turbulence_is_seeded():
    from qsim.sim import simulate

    sc = Scenario(name="t", waypoints=((0.3, 0.0, 0.2, 0.0),), duration=2.0, turbulence={"intensity": 0.5},
                  wind={"speed": [1.0, 0.0, 0.0]})
    a, b, c = simulate(sc, seed=5), simulate(sc, seed=5), simulate(sc, seed=6)
    for k in ("position", "wind", "drag_force"):
        assert np.array_equal(a[k], b[k]), f"{k}: same seed differs by {np.nanmax(np.abs(a[k] - b[k]))}"
    assert not np.array_equal(a["wind"], c["wind"]), "another seed gave the same wind"
    # the recorded wind is the wind field's sample at each control instant (physics step 10 k)
    w = a["wind"]
    ref = WindField(sc.aero_settings(), 1e-3, seed=5).block(2000)[::10]
    assert np.array_equal(w, ref), f"recorded wind differs from the field by {np.max(np.abs(w - ref))} m/s"
    assert a.metrics["max_wind_speed_mps"] == pytest.approx(float(np.max(np.linalg.norm(w, axis=1)))), a.metrics
    off = simulate(Scenario(name="t", waypoints=((0.3, 0.0, 0.2, 0.0),), duration=2.0), seed=5)
    assert np.all(np.isnan(off["wind"])) and off.metrics["max_wind_speed_mps"] is None, "off: the aero series are NaN"


def test_a_reused_plant_flies_each_runs_options():
    """Campaign workers reuse a plant across runs: each run must get its own options and wind seed, and a run
    without options must fly exactly as on a fresh plant (which uses the in-step callback)."""
    from qsim.plant.mujoco_plant import MujocoPlant
    from qsim.sim import simulate

    calm = Scenario(name="t", waypoints=((0.3, 0.0, 0.2, 0.0),), duration=1.0)
    windy = calm.with_overrides({"turbulence.intensity": 0.5, "aero.rotor_drag": 1.0})
    plant = MujocoPlant()
    runs = [(windy, 1), (windy, 2), (calm, 1)]
    reused = [simulate(sc, seed=s, plant=plant) for sc, s in runs]
    fresh = [simulate(sc, seed=s) for sc, s in runs]
    for (sc, s), a, b in zip(runs, reused, fresh):
        for k in ("position", "rotor_speeds", "wind"):
            assert np.array_equal(a[k], b[k], equal_nan=True), \
                f"{k}, seed {s}, options {sc.aero_settings().active}: reused plant differs by {np.nanmax(np.abs(a[k] - b[k]))}"
    assert not np.array_equal(reused[0]["wind"], reused[1]["wind"]), "the second run reused the first run's wind"


def test_turbulence_scales_follow_the_vehicle_height_with_the_10_ft_floor():
    """MIL-F-8785C's low-altitude form at the vehicle's height h (default): below the spec's 10 ft the scales are
    those of 10 ft (L_w = 3.048 m at 1 m, not 1 m), above it L_u = h/(0.177 + 0.000823 h)^1.2, L_w = h (ft) and
    σ_w = σ_u (0.177 + 0.000823 h)^0.4; ``turbulence.altitude`` fixes h (today's form, extrapolated below 10 ft);
    ``turbulence.w20`` gives σ_w = 0.1 W₂₀, σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4."""
    from qsim.plant.aero import TURBULENCE_FLOOR

    s = BASE.with_overrides({"turbulence.intensity": 1.0}).aero_settings()
    assert s.turbulence_follows_height and TURBULENCE_FLOOR == 3.048
    sig, L = s.turbulence_at(1.0)
    assert L == dryden_lengths(3.048) and L[2] == pytest.approx(3.048) and sig[2] == dryden_sigma_ratio(3.048)
    sig, L = s.turbulence_at(30.0)
    assert L == dryden_lengths(30.0) and L[2] == pytest.approx(30.0), L
    assert sig == (1.0, 1.0, pytest.approx(dryden_sigma_ratio(30.0))), sig
    assert s.turbulence_at(1e4)[1] == dryden_lengths(304.8)  # the form's ceiling, 1000 ft
    fixed = BASE.with_overrides({"turbulence.intensity": 1.0, "turbulence.altitude": 1.0}).aero_settings()
    assert not fixed.turbulence_follows_height and fixed.turbulence_at(30.0)[1] == dryden_lengths(1.0)
    assert dryden_lengths(1.0)[2] == pytest.approx(1.0)  # the fixed form below 10 ft: L_w = h, extrapolated
    w = BASE.with_overrides({"turbulence.w20": 15.4}).aero_settings()  # moderate: 30 kt
    sig, _ = w.turbulence_at(30.0)
    assert sig[2] == pytest.approx(1.54) and sig[0] == sig[1] == pytest.approx(1.54 / dryden_sigma_ratio(30.0))
    with pytest.raises(ValueError, match="turbulence"):
        BASE.with_overrides({"turbulence.w20": 15.4, "turbulence.intensity": 1.0}).aero_settings()


def test_the_plant_s_turbulence_scales_are_those_of_its_height():
    """A MuJoCo hover at 30 m: the wind field's filters are made for the scales at 30 m (the first block is
    generated at the reset height), at 1 m for those of the floor."""
    from qsim.plant.mujoco_plant import MujocoPlant
    from qsim.params import QuadParams

    s = BASE.with_overrides({"turbulence.intensity": 1.0}).aero_settings()
    p = QuadParams()
    for z, h in ((30.0, 30.0), (1.0, 3.048)):
        mp = MujocoPlant(p, 1e-3, aero=s)
        mp.reset(position=(0.0, 0.0, z))
        mp.step([p.hover_voltage] * 4, 0.01)
        assert mp._wind._scales == s.turbulence_at(h), (z, mp._wind._scales)


def test_fixed_altitude_option_reproduces_the_floor_series_and_height_changes_them():
    """Below 10 ft the height-following turbulence is the fixed-altitude form at 10 ft bit for bit (every series;
    the shipped turbulence flights, all below 3 m, are unchanged: tests/oracles/series_snapshot.py); at 30 m the
    wind differs from the fixed 10 ft one with the same seed."""
    from qsim.sim import simulate

    def fly(z, **turb):
        sc = Scenario(name="t", waypoints=((0.0, 0.0, z, 0.0),), initial_position=(0.0, 0.0, z), duration=2.0,
                      turbulence={"intensity": 0.5, **turb}, wind={"speed": [1.0, 0.0, 0.0]})
        return simulate(sc, seed=4)

    a, b = fly(1.0), fly(1.0, altitude=3.048)
    assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.series)
    hi, fixed = fly(30.0), fly(30.0, altitude=3.048)
    assert not np.array_equal(hi["wind"], fixed["wind"])
