"""The analytic-vs-MuJoCo cross-check suite, the same rows ``qsim crosscheck`` prints.

Each row carries its own tolerance and physical reason (qsim/crosscheck.py); here every checked row
must pass, for both parameter sets. A few rows are also tied to closed-form numbers from
docs/equations.md §4 written out literally, so the suite cannot drift along with the code."""

import math

import pytest

from qsim import load_params
from qsim.crosscheck import run_crosscheck

SETS = ("paper", "coherent")


@pytest.fixture(scope="module", params=SETS)
def rows(request):
    return request.param, run_crosscheck(load_params(request.param))


def test_every_checked_row_passes(rows):
    name, rs = rows
    failed = [f"{r.effect}: {r.quantity}: dev {r.deviation:.3e} > tol {r.tolerance:.3e}" for r in rs if r.passed is False]
    assert not failed, f"[{name}] " + "; ".join(failed)


def test_all_effects_are_covered(rows):
    _, rs = rows
    effects = {r.effect for r in rs}
    for e in ("hover", "motor step", "translational drag", "rotational drag", "gyroscopic", "rotor torques (8)",
              "free flight 3 s", "rotor coupling (not in (10))", "simplified model (12)",
              "wind (body drag)", "rotor drag", "axial inflow", "translational lift", "ground effect",
              "Dryden turbulence"):
        assert e in effects, f"missing effect row {e!r}"


def test_translational_lift_row_is_the_closed_form(rows):
    """Σ (b Ω_i² + k_h V²) at 5 m/s edgewise with k_h = 3.39e-3 (R/0.10)² kg/m (RotorPy's Hummingbird scaled to the
    rotor description's R = 0.10 (b/k_η)^(1/4)), written out: 1.759e-5 × 779025 + 4 × 6.0243e-3 × 25 N."""
    name, rs = rows
    (r,) = [r for r in _find(rs, "translational lift", "thrust") if r.passed is not None]
    assert r.passed, r
    if name == "paper":
        kh = 3.39e-3 * (1.759e-5 / 5.57e-6) ** 0.5
        assert r.analytic == pytest.approx(1.759e-5 * 779025 + 4 * kh * 25, rel=1e-12), r


def _find(rs, effect, text):
    hits = [r for r in rs if r.effect == effect and text in r.quantity]
    assert len(hits) >= 1, f"no row {effect!r} containing {text!r}"
    return hits


def test_drag_time_constants_match_closed_form(rows):
    _, rs = rows
    for text, tau in (("m/K_t,x", 14.0), ("m/K_t,y", 14.0), ("m/K_t,z", 9.3333)):
        r = _find(rs, "translational drag", text)[0]
        assert r.mujoco == pytest.approx(tau, rel=1e-3), (text, r.mujoco)
    for text, tau in (("about p", 0.132), ("about q", 0.132)):
        r = _find(rs, "rotational drag", text)[0]
        assert r.mujoco == pytest.approx(tau, rel=1e-2), (text, r.mujoco)


def test_gyroscopic_sign_opposes_the_printed_eq9(rows):
    """MuJoCo's spinning rotors give q̇ = −I_r Ω_r p / I_y (E6); printed (9) would give the opposite."""
    _, rs = rows
    r = _find(rs, "gyroscopic", "from p = 1 rad/s, Ω_r = -80")[0]
    expected = -5.626e-5 * (-80.0) * 1.0 / 0.0132
    assert r.mujoco == pytest.approx(expected, rel=1e-9), r.mujoco
    assert math.copysign(1, r.mujoco) != math.copysign(1, -expected)


def test_yaw_reaction_excess_is_the_rotor_inertia_fraction(rows):
    _, rs = rows
    r = _find(rs, "rotor coupling (not in (10))", "yaw accel. excess")[0]
    assert r.mujoco == pytest.approx(4 * 5.626e-5 / (0.0233 - 4 * 5.626e-5), rel=1e-9)


def test_free_flight_deviation_is_integration_error(rows):
    _, rs = rows
    pos = _find(rs, "free flight 3 s", "max position deviation")[0]
    ratio = _find(rs, "free flight 3 s", "deviation ratio")[0]
    assert pos.mujoco < 0.01 and 1.8 < ratio.mujoco < 2.2, (pos.mujoco, ratio.mujoco)


def test_smaller_physics_step_tightens_agreement():
    """At h = 0.5 ms the free-flight deviation halves again: the rows scale with MuJoCo's step."""
    rs = run_crosscheck(load_params("paper"), dt=5e-4, only=["free_flight", "motor_step"])
    failed = [r.quantity for r in rs if r.passed is False]
    assert not failed, failed
    pos = _find(rs, "free flight 3 s", "max position deviation")[0]
    assert pos.mujoco < 0.005, pos.mujoco
