"""Closed loop on the true state: error dynamics against eq. (31)-(32), the paper's experiments on
MuJoCo (issue acceptance numbers), determinism and crash handling."""

import math

import numpy as np
import pytest

from qsim import AnalyticPlant, QuadParams, Scenario, simulate
from qsim.control import Backstepping, ControlInput, ControllerConfig, Reference
from qsim.runner import load_scenario

TS = 0.01


def _step_errors(axis_step=0.01, n=500):
    """Analytic plant, full controller, exact nominal model: a 1 cm step of a held reference in x, y, z.
    The rotors start at the first sample's Ω_d, so the rotor loop starts without error (otherwise its
    slow κ = 0.95/s mode, which has nothing to do with (31), dominates the response)."""
    p = QuadParams()
    plant = AnalyticPlant(p, 1e-3)
    ctrl = Backstepping(p, ControllerConfig())
    ref = Reference.hold((axis_step, axis_step, 1.0 + axis_step), 0.0)
    plant.reset(position=(0, 0, 1))
    first = ctrl.compute(ControlInput.from_plant_state(plant.state), ref, None)
    plant.reset(position=(0, 0, 1), rotor_speeds=first.omega_d)
    E = []
    for _ in range(n):
        s = plant.state
        E.append(np.array(ref.pos) - s.position_W)
        plant.step(ctrl.step(ControlInput.from_plant_state(s), ref).u_volts, TS)
    return np.array(E)


def _fit_roots(e, order):
    """Least-squares AR(order) fit of the sampled error; continuous roots s = ln(z)/T_s."""
    A = np.column_stack([e[order - 1 - j: len(e) - 1 - j] for j in range(order)])
    c, *_ = np.linalg.lstsq(A, e[order:], rcond=None)
    z = np.roots(np.r_[1.0, -c]).astype(complex)
    return np.log(z) / TS


def _closest(roots, target):
    return roots[np.argmin(np.abs(roots - target))]


@pytest.fixture(scope="module")
def step_errors():
    return _step_errors()


def test_z_error_follows_eq31_roots(step_errors):
    """z: f acts directly, so the error obeys (31): s² + (a₁+a₂)s + (1+a₁a₂) = s² + 2.8s + 2.92,
    roots −1.4 ± 0.97980j (eq. (32), docs/equations.md §4). Tolerance 0.08 rad/s: the loop sees an
    effective 15 ms delay (half a sample of ZOH plus one sample of rotor lag from the backward-
    difference Ω̇_d), which moves the pair to ≈ −1.378 ± 1.01j."""
    roots = _fit_roots(step_errors[:, 2], 4)
    s = _closest(roots, complex(-1.4, 0.97980))
    assert abs(s - complex(-1.4, 0.97980)) < 0.08, roots


@pytest.mark.parametrize("axis, a1", [(0, 2.0), (1, 1.6)])
def test_xy_error_follows_eq31_in_cascade_with_the_attitude_loop(step_errors, axis, a1):
    """x, y: with η̇_d = η̈_d = 0 (docs/equations.md §0.5) the attitude loop filters the angle reference by
    (1+a₁a₂)/(s² + (a₁+a₂)s + (1+a₁a₂)) = 97/(s² + 20s + 97), so the horizontal error obeys (31) in
    cascade with it: s²(s² + 20s + 97) + 97((a₁+a₂)s + (1+a₁a₂)) = 0, whose ideal-attitude limit is (32).
    Its three slow roots must be found within 12 %: the continuous quartic omits the rotor loop (one
    sample of lag from the backward-difference Ω̇_d, the κ = 0.95/s error mode) and the 10 ms ZOH,
    which together move these closely spaced roots by up to 10 % (measured: y real root −2.00 vs −1.83).
    The roots of (32) alone are much further away, so the test does tell the cascade from (31)."""
    a2 = 1.2
    quartic = np.roots([1.0, 20.0, 97.0, 97.0 * (a1 + a2), 97.0 * (1.0 + a1 * a2)])
    fitted = _fit_roots(step_errors[:, axis], 4)
    for r in quartic:
        if abs(r) > 10:  # the fast attitude-side root is poorly excited; not checked
            continue
        f = _closest(fitted, r)
        assert abs(f - r) < 0.12 * abs(r), (axis, r, fitted)
    ideal = complex(-(a1 + a2) / 2, math.sqrt((1 + a1 * a2) - ((a1 + a2) / 2) ** 2))
    assert abs(_closest(fitted, ideal) - ideal) > 0.3 * abs(ideal), (ideal, fitted)


def test_point_on_mujoco_meets_the_issue_numbers():
    """Issue 3: point (1, −0.5, 0.8) m, yaw 0.5 rad from hover: ends within 1 cm and 0.5°, never more
    than 1 cm from the smoothed reference (an independent implementation stayed within 4 mm:
    max |ξ − ξ_d| = (3.5, 2.1, 0.4) mm, docs/equations.md §4 case A)."""
    res = simulate(load_scenario("point"))
    m = res.metrics
    assert not m["crashed"]
    assert m["final_position_error_m"] < 0.01, m
    assert m["final_yaw_error_rad"] < math.radians(0.5), m
    assert m["position_max_m"] < 0.01, m
    ax = np.max(np.abs(res["position"] - res["ref_position"]), axis=0)
    np.testing.assert_array_less(ax, [0.0040, 0.0025, 0.0010])  # reference case A: (3.5, 2.1, 0.4) mm
    lo, hi = m["rotor_speed_range_radps"]
    assert 439.0 < lo and hi < 446.0, (lo, hi)  # case A: Ω ∈ [439.5, 445.3] rad/s


@pytest.mark.parametrize("name", ["path", "spiral"])
def test_path_and_spiral_reach_every_waypoint(name):
    """On the MuJoCo plant, flying on the estimator with Table 4 noise (the scenarios' default)."""
    sc = load_scenario(name)
    assert sc.estimator and sc.plant == "mujoco" and sc.noise_scale == 1.0
    m = simulate(sc).metrics
    assert not m["crashed"], m["crash_reason"]
    assert m["waypoints_reached"] == m["waypoints_total"], m


def test_path_switch_times_match_the_reference_simulation():
    """docs/equations.md §4 case F (a 2 m square with +π/2 yaw per leg): switches at 3.69, 12.82, 21.95, 31.08 s.
    Our path's legs are 2 m long with the same yaw steps, so the first four switch times agree."""
    res = simulate(load_scenario("path").with_overrides({"estimator": False}))  # case F: perfect state
    times = [t for t, e in res.events if "reached" in e][:4]
    np.testing.assert_allclose(times, [3.69, 12.82, 21.95, 31.08], atol=0.02)


def test_compare_reports_both_controllers():
    from qsim.runner import run_scenario

    out = run_scenario(load_scenario("compare"), quiet=True)
    full, simp = out["metrics"]["full"], out["metrics"]["simplified"]
    assert full["position_rms_m"] < simp["position_rms_m"], (full, simp)  # the paper: "the latter performed better"
    assert simp["final_position_error_m"] < 0.01 and not simp["crashed"]


def test_same_scenario_and_seed_give_identical_summaries():
    sc = load_scenario("point").with_overrides({"duration": 5.0})
    a, b = simulate(sc, seed=3).metrics, simulate(sc, seed=3).metrics
    for key in ("wall_time_s", "real_time_factor"):
        a.pop(key), b.pop(key)
    assert a == b


def test_divergent_run_is_a_crash_with_a_summary(tmp_path):
    from qsim.runner import run_scenario

    sc = load_scenario("point").with_overrides({"duration": 3.0, "initial_body_rates": [40.0, 0.0, 0.0]})
    out = run_scenario(sc, summary=str(tmp_path / "s.json"), quiet=True)
    m = out["metrics"]["point"]
    assert m["crashed"] and "tilt" in m["crash_reason"], m
    assert m["crash_time_s"] < 1.0
    assert (tmp_path / "s.json").exists()


def test_controller_model_mismatch_is_possible():
    sc = load_scenario("point").with_overrides({"duration": 10.0, "controller_params.vehicle.m": 1.5})
    assert sc.controller_params().vehicle.m == 1.5 and sc.plant_params().vehicle.m == 1.4
    m = simulate(sc).metrics
    assert not m["crashed"]


def test_ground_contact_at_speed_is_a_crash():
    """With the scene's floor, a vehicle started 1 m up and sinking at 3 m/s, its controller told it
    weighs 0.7 kg (half the truth), hits the floor at speed: a crash with its reason."""
    sc = load_scenario("point").with_overrides({
        "model": "scene", "duration": 5.0, "initial_position": [0.0, 0.0, 1.0], "initial_velocity": [0.0, 0.0, -3.0],
        "waypoints": [[0.0, 0.0, 1.0, 0.0]], "controller_params.vehicle.m": 0.7,
    })
    m = simulate(sc).metrics
    assert m["crashed"] and "ground contact" in m["crash_reason"], m


def test_coherent_set_fails_with_the_paper_law_once_the_rotor_reaction_torque_is_modelled():
    """Physics finding (README "Parameters"): the analytic plant without the motors' reaction torque
    −I_r Σ s_i Ω̇_i flies `point` with the coherent d (docs/equations.md §4 case E: Ω ∈ [427.3, 456.8] rad/s);
    with it (as on MuJoCo) the paper's rotor law turns the backward-difference Ω̇_d feed-forward into a
    delayed feedback of the yaw acceleration and the loop diverges at 50 Hz until the motors saturate
    (the mechanism, with its eigenvalue, is tests/integration/test_yaw_channel.py). The reaction-aware yaw
    allocation flies the same plant."""
    from qsim.plant.analytic import AnalyticPlant

    sc = load_scenario("point").with_overrides({"params": "coherent", "plant": "analytic", "duration": 5.0})
    ok = simulate(sc).metrics
    bad = simulate(sc, plant=AnalyticPlant(sc.plant_params(), sc.physics_dt, rotor_coupling=True)).metrics
    lo, hi = ok["rotor_speed_range_radps"]
    assert ok["saturation_fraction"] == 0 and 425 < lo and hi < 458, ok["rotor_speed_range_radps"]
    assert bad["saturation_fraction"] > 0.5, bad["saturation_fraction"]
    sc_r = sc.with_overrides({"controller_settings.yaw_allocation": "reaction"})
    fixed = simulate(sc_r, plant=AnalyticPlant(sc.plant_params(), sc.physics_dt, rotor_coupling=True)).metrics
    assert fixed["saturation_fraction"] == 0 and fixed["position_max_m"] < 0.01, fixed  # tracks; 5 s: not arrived


@pytest.mark.parametrize("params", ["coherent", "paper"])
def test_reaction_yaw_allocation_flies_point_within_the_issue_bounds(params):
    """Issue 18: with Table 3's gains the reaction-aware yaw allocation flies `point` on MuJoCo for both
    sets: ends within 1 cm and 0.5°, within 1 cm of the reference, the per-axis bounds of the paper's law
    on the paper set (case A: (3.5, 2.1, 0.4) mm), and no saturation."""
    res = simulate(load_scenario("point").with_overrides(
        {"params": params, "controller_settings.yaw_allocation": "reaction"}))
    m = res.metrics
    assert not m["crashed"] and m["saturation_fraction"] == 0, m
    assert m["final_position_error_m"] < 0.01 and m["final_yaw_error_rad"] < math.radians(0.5), m
    assert m["position_max_m"] < 0.01, m
    ax = np.max(np.abs(res["position"] - res["ref_position"]), axis=0)
    np.testing.assert_array_less(ax, [0.0040, 0.0025, 0.0010])
    lo, hi = m["rotor_speed_range_radps"]
    if params == "paper":
        assert 439.0 < lo and hi < 446.0, (lo, hi)  # as the paper's law (case A: [439.5, 445.3])
    else:
        assert 425.0 < lo and hi < 458.0, (lo, hi)  # the analytic model's case E: [427.3, 456.8]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["path", "spiral"])
def test_reaction_yaw_allocation_flies_path_and_spiral_on_the_coherent_set(name):
    """On MuJoCo with the estimator and Table 4 noise (the scenarios' defaults): every waypoint, and the
    motors never saturate (the paper's law saturates them > 95 % of the time on this set)."""
    sc = load_scenario(name).with_overrides({"params": "coherent", "controller_settings.yaw_allocation": "reaction"})
    assert sc.estimator
    m = simulate(sc).metrics
    assert not m["crashed"], m["crash_reason"]
    assert m["waypoints_reached"] == m["waypoints_total"], m
    assert m["saturation_fraction"] == 0, m
