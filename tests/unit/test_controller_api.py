"""The controller seam (qsim.control.api): registry, names, settings, and the SE(3) controller's closed forms and
convergence on the analytic plant."""

import math

import numpy as np
import pytest

import qsim
from qsim import AnalyticPlant, QuadParams, Scenario
from qsim.control import ControlInput, ControllerConfig, Reference
from qsim.control.api import ControlOutput, State, controller_class
from qsim.control.se3 import SE3Controller, SE3Settings, vee_error

TS = 0.01
WP = ((1.0, 0.0, 1.0, 0.0),)


def _rot(axis, angle):
    """Rodrigues: rotation by ``angle`` about unit ``axis`` (rows)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def test_old_names_and_variant_setting_give_the_same_backstepping_config():
    old = Scenario(name="a", waypoints=WP, duration=1.0, controller="simplified")
    new = Scenario(name="a", waypoints=WP, duration=1.0, controller="backstepping",
                   controller_settings={"variant": "simplified"})
    assert old.controller_config() == new.controller_config(), (old.controller_config(), new.controller_config())
    assert new.controller_config().variant == "simplified", new.controller_config()
    assert Scenario(name="a", waypoints=WP, duration=1.0, controller="backstepping").controller_variant == "full"
    from qsim.control import Backstepping

    assert controller_class("full") is Backstepping and controller_class("backstepping") is Backstepping


@pytest.mark.parametrize("kw, words", [
    ({"controller": "nosuch"}, ["controller", "nosuch", "se3"]),
    ({"controller": "full", "controller_settings": {"variant": "simplified"}}, ["variant", "simplified", "full"]),
    ({"controller": "backstepping", "controller_settings": {"variant": "fancy"}}, ["variant", "fancy"]),
    ({"controller": "se3", "controller_settings": {"gains.A_xi1": [1, 1, 1]}}, ["controller_settings", "gains.A_xi1"]),
    ({"controller": "se3", "controller_settings": {"position_frequency": -1}}, ["position_frequency", "-1"]),
    ({"controller": "no_module_here:X"}, ["controller", "no_module_here"]),
])
def test_bad_controller_choices_name_the_field(kw, words):
    with pytest.raises(ValueError) as e:
        Scenario(name="a", waypoints=WP, duration=1.0, **kw)
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


class _Hover:
    """A registered controller: holds the hover voltage (tests the registry and the loop's generic step)."""

    series = {"hover_marker": (2, "-", "", "two constants")}

    def __init__(self, params, Ts, settings):
        self.u = params.hover_voltage

    def step(self, state, ref):
        return ControlOutput((self.u,) * 4, diagnostics={"hover_marker": (1.0, state.t)})


def test_registered_controller_flies_and_its_diagnostics_are_series():
    qsim.register_controller("test_hover", _Hover)
    with pytest.raises(ValueError, match="already taken"):
        qsim.register_controller("se3", _Hover)
    sc = Scenario(name="h", waypoints=((0.0, 0.0, 0.0, 0.0),), duration=0.5, plant="analytic", controller="test_hover")
    r = qsim.simulate(sc)
    d = r.series["hover_marker"]
    # column 1 is the control instant the loop passed: k T_s
    assert d.shape == (50, 2) and np.all(d[:, 0] == 1.0) and np.allclose(d[:, 1], np.arange(50) * TS), d[:3]
    # hover voltage from hover: the vehicle stays (within 1 mm: the rotors start at the hover speed)
    assert np.max(np.abs(r.series["position"])) < 1e-3, np.max(np.abs(r.series["position"]))
    assert np.all(r.series["u_volts"] == sc.plant_params().hover_voltage), r.series["u_volts"][:2]


def test_vee_error_is_sin_angle_times_axis():
    """e_R = ½(R_cᵀR − RᵀR_c)^∨ = sin θ · a when R = R_c · Rot(a, θ) (eq. (10))."""
    Rc = _rot((0.2, -0.5, 1.0), 0.7)
    for axis, angle in (((1, 0, 0), 0.3), ((0.3, 0.4, -0.5), 1.1), ((0, 0, 1), -0.2)):
        R = Rc @ _rot(axis, angle)
        e = np.array(vee_error(Rc.tolist(), R.tolist()))
        want = math.sin(angle) * np.asarray(axis, float) / np.linalg.norm(axis)
        assert np.allclose(e, want, atol=1e-12), (axis, angle, e, want)


def test_se3_at_the_reference_in_hover_asks_for_m_g_and_no_torque():
    p = QuadParams()
    c = SE3Controller(p, TS)
    s = State((0.1, 0.2, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.4), (0.0, 0.0, 0.0), (p.hover_speed,) * 4, (0.0,) * 3, 0.0)
    f, M, Rc, eR, eW = c.law(s, Reference.hold((0.1, 0.2, 1.0), 0.4))
    mg = p.vehicle.m * p.vehicle.g
    assert abs(f - mg) < 1e-12 * mg and max(map(abs, M)) < 1e-12, (f, mg, M)
    # a 10 cm error in x: the thrust direction tilts towards +x by atan(k_x 0.1 / (m g)) (eq. (12))
    f, M, Rc, eR, eW = c.law(s._replace(position_W=(0.0, 0.2, 1.0)), Reference.hold((0.1, 0.2, 1.0), 0.0))
    b3 = np.array(Rc)[:, 2]
    want = math.atan2(c.kx * 0.1, mg)
    assert abs(math.atan2(b3[0], b3[2]) - want) < 1e-12 and abs(b3[1]) < 1e-12, (b3, want)


def test_se3_error_converges_on_the_analytic_plant():
    """From a 10° tilt and a 5 cm offset: the position error and e_R decay exponentially (the closed loop's
    slowest mode, the rotor law's κ ≈ 0.95/s or the position loop's ζω = 1.62/s, bounds the rate: > 0.5/s)."""
    p = QuadParams()
    plant = AnalyticPlant(p, 1e-3)
    c = SE3Controller(p, TS, SE3Settings())
    ref = Reference.hold((0.05, -0.05, 1.05), 0.1)
    plant.reset(position=(0, 0, 1), rpy=(0.1, -0.1, 0.0))
    E, ER = [], []
    for k in range(800):
        s = plant.state
        out = c.step(State.from_input(ControlInput.from_plant_state(s), k * TS), ref)
        E.append(np.linalg.norm(np.array(ref.pos) - s.position_W))
        ER.append(np.linalg.norm(out.diagnostics["se3_attitude_error"]))
        plant.step(out.u_volts, TS)
    E, ER = np.array(E), np.array(ER)
    rate = math.log(E[300] / E[700]) / 4.0
    assert rate > 0.5 and E[-1] < 3e-3, (rate, E[::100])
    assert ER[-1] < 0.01 * ER[0], ER[::100]


def test_state_body_rates_are_R_r_times_euler_rates():
    from qsim.kinematics import R_r

    rpy, rates = (0.3, -0.2, 1.0), (0.1, -0.4, 0.25)
    s = State.from_input(ControlInput((0, 0, 0), (0, 0, 0), rpy, rates, (0,) * 4), 1.5)
    want = R_r(rpy) @ np.array(rates)
    assert np.allclose(s.omega_B, want, atol=1e-15) and s.t == 1.5, (s.omega_B, want)


def test_backstepping_config_default_unchanged():
    assert Scenario(name="a", waypoints=WP, duration=1.0).controller_config() == ControllerConfig(
        Ts=0.01, tilt_limit_rad=math.radians(35.0)), "the default scenario's controller config changed"
