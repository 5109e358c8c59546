"""Integral backstepping (``controller_settings.variant = "integral"``, docs/integral_backstepping.md):
a steady force leaves the offset the position loop (28) predicts with the paper's law and none with the integral
variant, on the analytic plant (closed form) and on MuJoCo (a steady wind); the ``ground`` scenario lands with it;
the anti-windup holds the integral while the law is limited."""

from __future__ import annotations

import numpy as np
import pytest

from qsim import Scenario
from qsim.control import Backstepping, ControlInput, ControllerConfig, ControllerGains, Reference
from qsim.params import QuadParams
from qsim.plant.analytic import AnalyticPlant
from qsim.runner import load_scenario
from qsim.sim import simulate

P = QuadParams()
G = ControllerGains()
KP = [1.0 + a1 * a2 for a1, a2 in zip(G.A_xi1, G.A_xi2)]  # I₃ + A_ξ2 A_ξ1 of eq. (28): 3.4, 2.92, 2.92
HOVER = (0.0, 0.0, 1.0)


class PushedPlant(AnalyticPlant):
    """The analytic plant (eq. (10) + (14)) with a constant external force F [N] in K_E (a steady wind's drag)."""

    def __init__(self, force, **kw):
        super().__init__(**kw)
        f, a = self._f, np.zeros(16)
        a[3:6] = np.asarray(force, dtype=float) / self.params.vehicle.m
        self._f = lambda x, u: f(x, u) + a


def _hover(variant: str, duration: float, **kw) -> Scenario:
    return Scenario(name="hover", waypoints=(HOVER + (0.0,),), initial_position=HOVER, duration=duration,
                    controller="backstepping", controller_settings={"variant": variant}, **kw)


@pytest.mark.parametrize("variant", ["full", "integral"])
def test_steady_force_offset_on_the_analytic_plant(variant):
    """F = (0.2, −0.1, 0.3) N on the analytic plant. The paper's law (28) at rest: m (1 + a₁a₂) q₁ + F = 0, so
    q₁ = ξ_d − ξ = −F / (m (1 + a₁a₂)) per axis (the drag term (16) vanishes at rest): (−0.0420, 0.0245, −0.0734) m,
    to 0.5 % after 25 s. Integral backstepping: per axis χ⃛ + (a₁+a₂)χ̈ + (1+a₁a₂+λ)χ̇ + a₂λχ = −F/m, so at rest
    q₁ = χ̇ = 0 and a₂λχ = −F/m: the offset is gone (< 1e-5 m, the slowest pole −0.80 1/s)."""
    F = np.array([0.2, -0.1, 0.3])
    r = simulate(_hover(variant, 25.0, plant="analytic"), plant=PushedPlant(F, params=P))
    q1 = np.asarray(HOVER) - r["position"][-1]
    assert not r.metrics["crashed"]
    if variant == "full":
        want = -F / (P.vehicle.m * np.asarray(KP))
        np.testing.assert_allclose(q1, want, rtol=5e-3)
    else:
        assert np.max(np.abs(q1)) < 1e-5, q1


def test_integral_removes_the_steady_wind_offset_on_mujoco():
    """MuJoCo, hover in a steady (2, 1, 0) m/s wind: the body drag K_t R_tᵀ(ζ̇ − w) is a force ≈ K_t w = (0.2, 0.1, 0)
    N at rest; the paper's law is left at −K_t w / (m (1 + a₁a₂)) = (−0.0420, −0.0245) m in x, y (2 %: the tilt
    turns the drag a little); the integral variant removes it (< 1e-4 m after 30 s)."""
    wind = {"wind.speed": [2.0, 1.0, 0.0]}
    kt = np.asarray(P.vehicle.Kt[:2])
    want = -kt * np.array([2.0, 1.0]) / (P.vehicle.m * np.asarray(KP[:2]))
    for variant in ("full", "integral"):
        r = simulate(_hover(variant, 30.0).with_overrides(wind))
        q1 = np.asarray(HOVER) - r["position"][-1]
        assert not r.metrics["crashed"], r.metrics
        if variant == "full":
            np.testing.assert_allclose(q1[:2], want, rtol=0.02)
        else:
            assert np.max(np.abs(q1)) < 1e-4, q1


def test_ground_scenario_lands_with_the_integral_variant():
    """``ground`` with the ground effect: the paper's law stops ≈ 0.135 m above the landing waypoint (4 of 5
    waypoints); the integral variant lands within 1 cm of it (all 5)."""
    sc = load_scenario("ground")
    runs = dict(sc.runs())
    full = simulate(runs["ground effect"]).metrics
    integral = simulate(runs["ground effect, integral"]).metrics
    assert full["final_position_error_m"] > 0.08 and full["waypoints_reached"] == 4, full
    assert integral["final_position_error_m"] < 0.01 and integral["waypoints_reached"] == 5, integral
    assert not integral["crashed"]


def _x(pos, om=441.8):
    return ControlInput(tuple(pos), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (om,) * 4)


def test_integral_state_and_anti_windup():
    """χ grows by T_s q₁ per sample (after the first, which only starts the clock); it is held while the tilt is at
    its limit or a voltage is clipped, and bounded by integral_limit / (a₂ λ)."""
    cfg = ControllerConfig(variant="integral")
    c = Backstepping(P, cfg)
    ref = Reference.hold(HOVER, 0.1)
    x = _x((0.0, 0.01, 0.98))
    for _ in range(11):
        c.step(x, ref)
    np.testing.assert_allclose(c.integral, (0.0, -0.01 * 0.1, 0.02 * 0.1, 0.1 * 0.1), rtol=1e-9)
    # a 5 m step sideways: the tilt limit (and the voltages) clip; χ_x, χ_y do not move
    c2 = Backstepping(P, cfg)
    far = _x((5.0, 0.0, 1.0))
    cmd = [c2.step(far, ref) for _ in range(20)]
    assert all(k.tilt_limited for k in cmd) and c2.integral[:3] == (0.0, 0.0, 0.0), c2.integral
    # the bound: |a₂ λ χ| ≤ integral_limit
    lim = (0.01, 0.01, 0.01, 0.01)
    c3 = Backstepping(P, ControllerConfig(variant="integral", integral_limit=lim))
    for _ in range(200):
        c3.step(_x((0.0, 0.0, 0.95)), ref)
    a2 = (*G.A_xi2, G.A_eta2[2])
    np.testing.assert_allclose(c3.integral[2], lim[2] / (a2[2] * G.Lambda[2]), rtol=1e-12)
    c3.reset()
    assert c3.integral == (0.0,) * 4


def test_full_and_integral_agree_without_an_error():
    """On the reference with no error the integral stays 0 and the integral variant commands what ``full`` does."""
    x, ref = _x(HOVER), Reference.hold(HOVER, 0.0)
    a, b = Backstepping(P), Backstepping(P, ControllerConfig(variant="integral"))
    for _ in range(5):
        ca, cb = a.step(x, ref), b.step(x, ref)
    assert b.integral == (0.0,) * 4
    np.testing.assert_allclose(ca.u_volts, cb.u_volts, rtol=1e-14)


def test_se3_integral_term_removes_the_steady_wind_offset():
    """SE(3) in hover in a steady (2, 1, 0) m/s wind on MuJoCo: without the integral term e_x rests at
    K_t w / (m ω_x²) = (0.0441, 0.0220) m (eq. (12) at rest: k_x e_x = F_wind, 2 %); with ``integral_gain`` = 1 1/s³
    the offset is gone (< 1e-4 m after 30 s)."""
    from qsim.control.se3 import SE3Settings

    w = SE3Settings().position_frequency
    want = np.asarray(P.vehicle.Kt[:2]) * np.array([2.0, 1.0]) / (P.vehicle.m * w * w)
    for ki in (0.0, 1.0):
        sc = Scenario(name="hover", waypoints=(HOVER + (0.0,),), initial_position=HOVER, duration=30.0, controller="se3",
                      controller_settings={"integral_gain": ki}, wind={"speed": [2.0, 1.0, 0.0]})
        r = simulate(sc)
        ex = r["position"][-1] - np.asarray(HOVER)
        assert not r.metrics["crashed"]
        if ki == 0.0:
            np.testing.assert_allclose(ex[:2], want, rtol=0.02)
        else:
            assert np.max(np.abs(ex)) < 1e-4, ex


def test_se3_rpy_d_are_the_angles_of_R_c():
    """The recorded rpy_d of SE(3) are R_c's own Z-Y-X angles (its yaw atan2(R_c,21, R_c,11), on Ψ_d's continuous
    branch), not (Φ_c, Θ_c, Ψ_d): with R_c tilted 35° at 45° off the heading the two yaws differ by 11.1°."""
    import math

    from qsim.control.api import State
    from qsim.control.se3 import SE3Controller
    from qsim.kinematics import rpy_from_R

    c = SE3Controller(P, 0.01)
    psi_d = 0.7 + 4 * math.pi  # a continuous yaw two turns on
    s = State((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, psi_d), (0.0, 0.0, 0.0), (P.hover_speed,) * 4,
              (0.0,) * 3, 0.0)
    g = P.vehicle.g
    a, d = g * math.tan(math.radians(35.0)), psi_d + math.pi / 4  # 35° of tilt, 45° off the heading
    acc = (a * math.cos(d), a * math.sin(d), 0.0)
    ref = Reference((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), acc, psi_d, 0.0, 0.0)
    _, _, Rc, _, _ = c.law(s, ref)
    out = c.step(s, ref)
    want = rpy_from_R(Rc)
    assert out.rpy_d[:2] == pytest.approx(want[:2], abs=1e-12)
    assert math.remainder(out.rpy_d[2] - want[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert abs(out.rpy_d[2] - psi_d) < math.pi and math.degrees(abs(out.rpy_d[2] - psi_d)) == pytest.approx(11.14, abs=0.01), (out.rpy_d, psi_d)
