"""The analytic model: closed-form checks and conservation laws that do not use the model's own output."""

import math

import numpy as np
import pytest

from qsim import AnalyticPlant, QuadParams, load_params
from qsim.plant.analytic import full_dynamics, rotor_forces, simplified_dynamics
from qsim.kinematics import R_r, R_t


def hover_state(p, z=1.0):
    x = np.zeros(16)
    x[2] = z
    x[12:16] = p.hover_speed
    return x


def test_hover_residual_is_zero():
    p = QuadParams()
    u = [p.hover_voltage] * 4
    for f in (lambda x, u: full_dynamics(x, u, p), lambda x, u: simplified_dynamics(x, u, p),
              lambda x, u: full_dynamics(x, u, p, rotor_coupling=True)):
        assert np.max(np.abs(f(hover_state(p), u))) < 1e-12


def test_eq8_torques_and_lift():
    p = QuadParams()
    om = [400.0, 410.0, 420.0, 430.0]
    T1, T2, T3, f = rotor_forces(om, p)
    l, b, d = 0.23, 1.759e-5, 1.759e-6
    assert T1 == pytest.approx(l * b * (430**2 - 410**2))
    assert T2 == pytest.approx(l * b * (420**2 - 400**2))
    assert T3 == pytest.approx(d * (410**2 + 430**2 - 400**2 - 420**2))
    assert f == pytest.approx(b * (400**2 + 410**2 + 420**2 + 430**2))


def test_free_fall_and_drag_closed_form():
    """Rotors stopped, no voltage: z̈ = −g − K_t,z ż / m exactly (level attitude)."""
    p = QuadParams()
    x = np.zeros(16)
    x[5] = 2.0
    xd = full_dynamics(x, [0.0] * 4, p)
    assert xd[5] == pytest.approx(-9.81 - 0.15 * 2.0 / 1.4, abs=1e-12)
    assert np.all(xd[12:16] == 0.0)  # friction k_Ω,0 cannot spin a stopped rotor backwards


def test_gyroscopic_sign_is_physical():
    """T_g = I_r Ω_r (q, −p, 0) (E6): with p > 0 and Ω_r < 0, q̇ > 0; the printed (9) flips it."""
    p = load_params(overrides={"vehicle.Kr": [0.0, 0.0, 0.0]})
    x = hover_state(p)
    x[12:16] = [460.0, 420.0, 460.0, 420.0]
    x[9] = 1.0  # Φ̇ = p at level attitude
    om_r = 420 + 420 - 460 - 460
    q_dot = full_dynamics(x, [17.0] * 4, p)[10]
    assert q_dot == pytest.approx(-p.rotor.Ir * om_r / p.vehicle.Iy, rel=1e-12)
    assert full_dynamics(x, [17.0] * 4, p, gyro="paper")[10] == pytest.approx(-q_dot, rel=1e-12)
    assert simplified_dynamics(x, [17.0] * 4, p)[10] == pytest.approx(q_dot, rel=1e-12)


def _world_angular_momentum(p, x):
    eta, deta, om = x[6:9], x[9:12], x[12:16]
    w = R_r(eta) @ deta
    h = p.rotor.Ir * (om[0] - om[1] + om[2] - om[3])
    L_B = np.array(p.inertia) * w + np.array([0.0, 0.0, h])
    return R_t(eta) @ L_B


def test_angular_momentum_conserved_without_external_torque():
    """d = 0, K_r = 0 and Ω₁ = Ω₃, Ω₂ = Ω₄ leave no external torque about the CoG, so R_t(Iω + h)
    is conserved: a check of eq. (10)'s rotational row, R_r, Ṙ_r and the gyroscopic term together.
    With the rotor coupling the motor torques are internal, so it holds while the rotors accelerate."""
    p = load_params(overrides={"rotor.d": 0.0, "vehicle.Kr": [0.0, 0.0, 0.0]})
    om = [450.0, 430.0, 450.0, 430.0]
    volts_hold = [p.equilibrium_voltage(o) for o in om]
    for coupling, volts in ((False, volts_hold), (True, volts_hold), (True, [20.0, 15.0, 20.0, 15.0])):
        plant = AnalyticPlant(p, 1e-4, rotor_coupling=coupling)
        plant.reset(rpy=(0.3, -0.2, 0.5), body_rates=(1.5, -2.0, 0.8), rotor_speeds=om)
        L0 = _world_angular_momentum(p, plant.x)
        plant.step(volts, 0.5)
        L1 = _world_angular_momentum(p, plant.x)
        np.testing.assert_allclose(L1, L0, atol=1e-9, err_msg=f"coupling={coupling}")
    # eq. (10) lacks the reaction to rotor acceleration, so there accelerating rotors change L:
    plant = AnalyticPlant(p, 1e-4)
    plant.reset(rpy=(0.3, -0.2, 0.5), body_rates=(1.5, -2.0, 0.8), rotor_speeds=om)
    L0 = _world_angular_momentum(p, plant.x)
    plant.step([20.0, 15.0, 20.0, 15.0], 0.5)
    assert np.linalg.norm(_world_angular_momentum(p, plant.x) - L0) > 1e-4


def test_simplified_equals_full_without_friction_at_small_angles():
    p = load_params(overrides={"vehicle.Kt": [0, 0, 0], "vehicle.Kr": [0, 0, 0]})
    x = hover_state(p)
    x[6:9] = [1e-7, -2e-7, 0.3]
    x[9:12] = [1e-7, 1e-7, 0.2]
    x[12:16] = [445.0, 440.0, 439.0, 443.0]
    u = [17.3, 17.1, 17.2, 17.25]
    np.testing.assert_allclose(full_dynamics(x, u, p), simplified_dynamics(x, u, p), atol=1e-6)


def test_rk4_converges_at_fourth_order():
    p = QuadParams()
    def run(dt):
        plant = AnalyticPlant(p, dt)
        plant.reset(rpy=(0.1, 0.1, 0.2), body_rates=(0.5, -0.5, 0.3), rotor_speeds=[450, 430, 440, 445])
        plant.step([17.5, 17.0, 17.4, 16.9], 0.2)
        return plant.x
    ref = run(1e-4)
    e1 = np.max(np.abs(run(4e-3) - ref))
    e2 = np.max(np.abs(run(2e-3) - ref))
    assert 12 < e1 / e2 < 20, (e1, e2)


def test_specific_force_at_rest_and_in_rotation():
    p = load_params(overrides={"imu.rpy": [0, 0, 0], "imu.position_B": [0, 0, 0]})
    plant = AnalyticPlant(p)
    plant.reset(position=(0, 0, 1))
    np.testing.assert_allclose(plant.state.specific_force_S, (0, 0, 9.81), atol=1e-9)
    # steady yaw rotation, IMU at p_s = (0.1, 0, 0): centripetal −r² p_s
    p2 = load_params(overrides={"imu.rpy": [0, 0, 0], "imu.position_B": [0.1, 0, 0],
                                "vehicle.Kr": [0, 0, 0]})
    plant = AnalyticPlant(p2)
    plant.reset(position=(0, 0, 1), body_rates=(0, 0, 2.0))
    a = plant.state.specific_force_S
    np.testing.assert_allclose(a, (-0.1 * 4.0, 0.0, 9.81), atol=1e-9)


def test_voltage_clipping_and_validation():
    p = QuadParams()
    plant = AnalyticPlant(p)
    plant.hold([100.0, -5.0, 17.0, 17.0])
    assert plant._u[:2] == [24.0, 0.0]
    full = AnalyticPlant(p)
    full.hold([24.0, 0.0, 17.0, 17.0])
    np.testing.assert_allclose(plant.state.specific_force_S, full.state.specific_force_S, atol=0)
    with pytest.raises(ValueError, match="model must be"):
        AnalyticPlant(p, model="fancy")
    with pytest.raises(ValueError, match="dt must be"):
        AnalyticPlant(p, dt=-1)
