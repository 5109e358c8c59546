"""Backstepping controller (Section 4.2 corrected per docs/equations.md §2.5) against closed-form numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qsim.control import Backstepping, ControlInput, ControllerConfig, ControllerGains, Reference
from qsim.control.backstepping import GYRO_SIGNS
from qsim.params import QuadParams, load_params
from qsim.plant.analytic import GYRO_SIGNS as PLANT_GYRO_SIGNS
from qsim.plant.analytic import full_dynamics, rotor_forces, simplified_dynamics

P = QuadParams()  # Table 2 as printed
M, G = 1.4, 9.81
OMEGA_H = 441.810  # √(mg/4b), docs/equations.md §4
U_H = 17.2448  # hover voltage from (14), §4


def hover_input(pos=(0.0, 0.0, 1.0), yaw=0.0, omega=None):
    w = P.hover_speed if omega is None else omega
    return ControlInput(tuple(pos), (0.0, 0.0, 0.0), (0.0, 0.0, yaw), (0.0, 0.0, 0.0), (w,) * 4)


def mix_forward(omega_sq, l=0.23, b=1.759e-5, d=1.759e-6):
    """Eq. (8) written out from Table 2: (T₁, T₂, T₃, f) from Ω²."""
    w1, w2, w3, w4 = omega_sq
    return (l * b * (w4 - w2), l * b * (w3 - w1), d * (w2 + w4 - w1 - w3), b * (w1 + w2 + w3 + w4))


def test_kappa():
    ctl = Backstepping(P)
    for k in ctl.kappa:
        assert abs(k - 0.947576) < 5e-7, f"κ = {k:.7f}, expected (1 + 0.04·0.016)/(1 + 0.056) = 0.947576"


def test_gyro_sign_table_matches_plant():
    assert GYRO_SIGNS == PLANT_GYRO_SIGNS, f"controller {GYRO_SIGNS} vs plant {PLANT_GYRO_SIGNS}"


def test_allocation_is_exact_inverse_of_eq8():
    ctl = Backstepping(P)
    rng = np.random.default_rng(1)
    for _ in range(50):
        T = rng.uniform(-0.5, 0.5, 3)
        f = rng.uniform(5.0, 25.0)
        back = mix_forward(ctl.allocate(T.tolist(), f))
        want = (*T, f)
        err = max(abs(a - b) for a, b in zip(back, want))
        assert err < 1e-12, f"(8)∘(42) of T={T}, f={f:.3f} gives {back}, error {err:.2e}"
    # the same through the plant's own eq. (8)
    osq = ctl.allocate((0.01, -0.02, 0.003), 14.0)
    back = rotor_forces([math.sqrt(v) for v in osq], P)
    assert max(abs(a - b) for a, b in zip(back, (0.01, -0.02, 0.003, 14.0))) < 1e-12, f"plant (8) gives {back}"


def test_allocation_hover_speed_not_1397():
    ctl = Backstepping(P)
    osq = ctl.allocate((0.0, 0.0, 0.0), M * G)
    for i, v in enumerate(osq):
        w = math.sqrt(v)
        assert abs(w - OMEGA_H) < 5e-4, f"Ω_{i + 1} = {w:.4f}, expected 441.810 (the printed (42) gives 1397.1)"


@pytest.mark.parametrize("variant", ["full", "simplified"])
def test_hover_gives_hover_voltage_and_no_flags(variant):
    ctl = Backstepping(P, ControllerConfig(variant=variant))
    cmd = ctl.compute(hover_input(), Reference.hold((0.0, 0.0, 1.0), 0.0), None)
    for i in range(4):
        assert abs(cmd.u_volts[i] - U_H) < 5e-5, f"u_{i + 1} = {cmd.u_volts[i]:.5f} V, expected 17.2448 V"
        assert abs(cmd.omega_d[i] - OMEGA_H) < 5e-4, f"Ω_d,{i + 1} = {cmd.omega_d[i]:.4f}, expected 441.810"
    assert abs(cmd.f - M * G) < 1e-12, f"f = {cmd.f!r} N, expected mg = {M * G}"
    assert max(map(abs, cmd.T)) < 1e-15 and max(map(abs, cmd.rpy_d)) < 1e-15, f"T = {cmd.T}, rpy_d = {cmd.rpy_d}"
    assert not cmd.tilt_limited and not cmd.lift_clamped and not any(cmd.saturated), f"flags set at hover: {cmd}"
    # a second sample with Ω_d(k−1) = Ω_d(k): Ω̇_d = 0, same voltage, counters stay 0
    ctl.step(hover_input(), Reference.hold((0.0, 0.0, 1.0), 0.0))
    cmd2 = ctl.step(hover_input(), Reference.hold((0.0, 0.0, 1.0), 0.0))
    assert abs(cmd2.u_volts[0] - U_H) < 5e-5, f"second sample u = {cmd2.u_volts[0]:.5f}, expected 17.2448"
    counts = (ctl.tilt_limited_count, ctl.lift_clamped_count, ctl.saturated_samples, ctl.steps)
    assert counts == (0, 0, 0, 2), f"(tilt, lift, saturated, steps) = {counts}, expected (0, 0, 0, 2)"


def test_rotor_law_feedback_closed_form():
    # hover command, rotors 10 rad/s slow, Ω̇_d = 0: u = (k₀ + k₁Ω + k₂Ω² + κ·10)/k_u
    ctl = Backstepping(P)
    w = P.hover_speed - 10.0
    ref = Reference.hold((0.0, 0.0, 1.0), 0.0)
    od = ctl.compute(hover_input(omega=w), ref, None).omega_d
    cmd = ctl.compute(hover_input(omega=w), ref, od)
    want = (94.37 + 3.02 * w + 0.005 * w * w + 0.947576 * 10.0) / 139.44
    assert abs(cmd.u_volts[0] - want) < 1e-6, f"u = {cmd.u_volts[0]:.6f} V, expected {want:.6f} V"


def test_rotor_law_feedforward_backward_difference():
    # Ω_d(k−1) = Ω_h − 1, Ω_d(k) = Ω_h: Ω̇_d = 1/T_s = 100 rad/s², u = u_h + 100/k_u
    ctl = Backstepping(P)
    prev = (P.hover_speed - 1.0,) * 4
    cmd = ctl.compute(hover_input(), Reference.hold((0.0, 0.0, 1.0), 0.0), prev)
    want = U_H + 100.0 / 139.44
    assert abs(cmd.u_volts[2] - want) < 1e-4, f"u = {cmd.u_volts[2]:.5f} V, expected {want:.5f} V (17.9620)"


def test_position_law_small_errors_closed_form():
    ctl = Backstepping(P)
    # x error δ = 0.5 m, level, at rest, Ψ = 0: ν = (3.4 δ, 0, g), f = mg, Θ_d = asin(3.4 δ/g), Φ_d = 0
    cmd = ctl.compute(hover_input((0.0, 0.0, 1.0)), Reference.hold((0.5, 0.0, 1.0), 0.0), None)
    want = math.asin(3.4 * 0.5 / G)
    assert abs(cmd.rpy_d[1] - want) < 1e-12 and abs(cmd.rpy_d[0]) < 1e-15, f"rpy_d = {cmd.rpy_d}, Θ_d expected {want}"
    # y error δ = 0.5 m: ν_y = (1 + 1.6·1.2) δ = 2.92 δ → Φ_d = −asin(2.92 δ/g)
    cmd = ctl.compute(hover_input((0.0, 0.0, 1.0)), Reference.hold((0.0, 0.5, 1.0), 0.0), None)
    want = -math.asin(2.92 * 0.5 / G)
    assert abs(cmd.rpy_d[0] - want) < 1e-12 and abs(cmd.rpy_d[1]) < 1e-12, f"rpy_d = {cmd.rpy_d}, Φ_d expected {want}"
    # yawed by +90°: a +x error needs a positive roll (R_z(90°) R_x(Φ) e₃ = (sin Φ, 0, cos Φ))
    cmd = ctl.compute(hover_input((0.0, 0.0, 1.0), yaw=math.pi / 2), Reference.hold((0.5, 0.0, 1.0), math.pi / 2), None)
    want = math.asin(3.4 * 0.5 / G)
    assert abs(cmd.rpy_d[0] - want) < 1e-12 and abs(cmd.rpy_d[1]) < 1e-12, f"rpy_d = {cmd.rpy_d}, Φ_d expected {want}"
    # z error δ = 0.3 m: f = m (g + 2.92 δ)
    cmd = ctl.compute(hover_input((0.0, 0.0, 1.0)), Reference.hold((0.0, 0.0, 1.3), 0.0), None)
    want = M * (G + 2.92 * 0.3)
    assert abs(cmd.f - want) < 1e-12, f"f = {cmd.f!r}, expected {want!r}"


def test_yaw_torque_closed_form_and_no_wrapping():
    ctl = Backstepping(P)
    # level, at rest: T₃ = I_z (1 + 12·8) δΨ = 0.0233·97 δΨ; the error 2π + 0.1 is not wrapped
    for dpsi in (0.1, 2 * math.pi + 0.1):
        cmd = ctl.compute(hover_input(), Reference.hold((0.0, 0.0, 1.0), dpsi), None)
        want = 2.33e-2 * 97.0 * dpsi
        assert abs(cmd.T[2] - want) < 1e-12, f"ΔΨ = {dpsi}: T₃ = {cmd.T[2]!r}, expected {want!r}"
        assert abs(cmd.T[0]) < 1e-15 and abs(cmd.T[1]) < 1e-15, f"T = {cmd.T}, expected only T₃"


def _fixed_point(ctl, x, ref, prev):
    """Iterate until the measured rotor speeds equal Ω_d, so that the plant's (8) and h see the same Ω."""
    for _ in range(30):
        cmd = ctl.compute(x, ref, prev)
        x = x._replace(rotor_speeds=cmd.omega_d)
    return x, ctl.compute(x, ref, prev)


@pytest.mark.parametrize("gyro", ["physical", "paper"])
def test_full_law_gives_designed_error_dynamics_on_the_plant(gyro):
    """With Ω = Ω_d, the full plant (10) must give η̈ = η̈_d + (1 + a₁a₂) q + (a₁ + a₂) q̇ (eq. (38)) and
    z̈ = z̈_d + 2.92 q_z + 2.8 q̇_z (eq. (28), z row; (33) uses the measured attitude)."""
    rng = np.random.default_rng(7)
    ctl = Backstepping(P, ControllerConfig(gyro=gyro))
    for _ in range(20):
        x = ControlInput(
            tuple(rng.uniform(-1, 1, 3)), tuple(rng.uniform(-1, 1, 3)),
            (*rng.uniform(-0.3, 0.3, 2), rng.uniform(-3, 3)), tuple(rng.uniform(-0.5, 0.5, 3)), (441.8,) * 4,
        )
        ref = Reference(tuple(np.add(x.position_W, rng.uniform(-0.1, 0.1, 3))), tuple(rng.uniform(-0.5, 0.5, 3)),
                        tuple(rng.uniform(-0.5, 0.5, 3)), x.rpy[2] + rng.uniform(-0.1, 0.1), rng.uniform(-0.5, 0.5),
                        rng.uniform(-0.5, 0.5))
        x, cmd = _fixed_point(ctl, x, ref, None)
        assert min(ctl.allocate(cmd.T, cmd.f)) > 0 and not cmd.tilt_limited, f"precondition: no clipping, {cmd}"
        state = np.array([*x.position_W, *x.velocity_W, *x.rpy, *x.rpy_rate, *x.rotor_speeds])
        xdot = full_dynamics(state, cmd.u_volts, P, gyro=gyro)
        eta_d = np.array(cmd.rpy_d)
        deta_d = np.array([0.0, 0.0, ref.yaw_rate])
        want = np.array([0.0, 0.0, ref.yaw_acc]) + 97.0 * (eta_d - x.rpy) + 20.0 * (deta_d - np.array(x.rpy_rate))
        err = np.max(np.abs(xdot[9:12] - want))
        assert err < 1e-8, f"gyro={gyro}: plant η̈ = {xdot[9:12]}, designed {want}, error {err:.2e}"
        want_z = ref.acc[2] + 2.92 * (ref.pos[2] - x.position_W[2]) + 2.8 * (ref.vel[2] - x.velocity_W[2])
        assert abs(xdot[5] - want_z) < 1e-9, f"plant z̈ = {xdot[5]!r}, designed {want_z!r}"


def test_full_law_horizontal_acceleration_at_desired_attitude():
    """At the attitude (Φ_d, Θ_d, Ψ) the plant's ζ̈ equals ν + f_ξ = ξ̈_d + 3.4/2.92 q + 3.2/2.8 q̇ per axis."""
    ctl = Backstepping(P)
    x = ControlInput((0.2, -0.1, 1.0), (0.3, -0.2, 0.1), (0.0, 0.0, 0.4), (0.0, 0.0, 0.0), (441.8,) * 4)
    ref = Reference((0.5, 0.2, 1.1), (0.1, 0.1, 0.0), (0.05, -0.02, 0.01), 0.4, 0.0, 0.0)
    for _ in range(60):  # (33) uses the measured attitude: iterate until it equals the desired one
        cmd = ctl.compute(x, ref, None)
        x = x._replace(rpy=(cmd.rpy_d[0], cmd.rpy_d[1], 0.4), rotor_speeds=cmd.omega_d)
    cmd = ctl.compute(x, ref, None)
    state = np.array([*x.position_W, *x.velocity_W, *x.rpy, *x.rpy_rate, *cmd.omega_d])
    acc = full_dynamics(state, cmd.u_volts, P)[3:6]
    kp, kd = np.array([3.4, 2.92, 2.92]), np.array([3.2, 2.8, 2.8])
    want = np.array(ref.acc) + kp * np.subtract(ref.pos, x.position_W) + kd * np.subtract(ref.vel, x.velocity_W)
    err = np.max(np.abs(acc - want))
    assert err < 1e-9, f"plant ζ̈ = {acc}, designed {want}, error {err:.2e}"


def test_simplified_law_gives_designed_attitude_dynamics_on_simplified_plant():
    rng = np.random.default_rng(3)
    ctl = Backstepping(P, ControllerConfig(variant="simplified"))
    for _ in range(20):
        x = ControlInput((0.0, 0.0, 1.0), tuple(rng.uniform(-1, 1, 3)), (*rng.uniform(-0.3, 0.3, 2), 0.5),
                         tuple(rng.uniform(-0.5, 0.5, 3)), (441.8,) * 4)
        ref = Reference((0.1, -0.1, 1.05), (0.0, 0.0, 0.0), (0.3, 0.3, 0.3), 0.6, 0.2, 0.7)
        x, cmd = _fixed_point(ctl, x, ref, None)
        assert min(ctl.allocate(cmd.T, cmd.f)) > 0 and not cmd.tilt_limited, f"precondition: no clipping, {cmd}"
        state = np.array([*x.position_W, *x.velocity_W, *x.rpy, *x.rpy_rate, *x.rotor_speeds])
        ddeta = simplified_dynamics(state, cmd.u_volts, P)[9:12]
        # eq. (39) with η̈_d = 0 (the acc and yaw_acc of the reference are ignored)
        want = 97.0 * (np.array(cmd.rpy_d) - x.rpy) + 20.0 * (np.array([0.0, 0.0, 0.2]) - np.array(x.rpy_rate))
        err = np.max(np.abs(ddeta - want))
        assert err < 1e-8, f"simplified plant η̈ = {ddeta}, designed {want}, error {err:.2e}"


def test_simplified_ignores_reference_acceleration_unless_asked():
    ref0 = Reference.hold((0.0, 0.0, 1.0), 0.0)
    ref1 = ref0._replace(acc=(1.0, 0.0, 1.0), yaw_acc=1.0)
    x = hover_input()
    s = Backstepping(P, ControllerConfig(variant="simplified"))
    assert s.compute(x, ref1, None) == s.compute(x, ref0, None), "simplified (39) must set ξ̈_d = η̈_d = 0"
    sff = Backstepping(P, ControllerConfig(variant="simplified", acc_feedforward=True))
    cmd = sff.compute(x, ref1, None)
    assert abs(cmd.f - M * (G + 1.0)) < 1e-12, f"with acc_feedforward: f = {cmd.f!r}, expected m(g+1) = {M * (G + 1)}"
    assert abs(cmd.T[2] - 2.33e-2) < 1e-12, f"with acc_feedforward: T₃ = {cmd.T[2]!r}, expected I_z·1 = 0.0233"


def test_tilt_limited_for_huge_position_error():
    ctl = Backstepping(P)
    lim = math.radians(35.0)
    cmd = ctl.compute(hover_input(), Reference.hold((100.0, 0.0, 1.0), 0.0), None)
    msg = f"Θ_d = {math.degrees(cmd.rpy_d[1])}°, expected 35°, flag {cmd.tilt_limited}"
    assert cmd.tilt_limited and abs(cmd.rpy_d[1] - lim) < 1e-12, msg
    cmd = ctl.compute(hover_input(), Reference.hold((0.0, 100.0, 1.0), 0.0), None)
    msg = f"Φ_d = {math.degrees(cmd.rpy_d[0])}°, expected −35°, flag {cmd.tilt_limited}"
    assert cmd.tilt_limited and abs(cmd.rpy_d[0] + lim) < 1e-12, msg
    cmd = ctl.compute(hover_input(), Reference.hold((100.0, 100.0, 1.0), 0.0), None)
    assert cmd.tilt_limited and max(abs(cmd.rpy_d[0]), abs(cmd.rpy_d[1])) <= lim + 1e-12, f"rpy_d = {cmd.rpy_d}"


def test_lift_clamped_when_falling_is_commanded():
    ctl = Backstepping(P)
    cmd = ctl.compute(hover_input(), Reference.hold((0.0, 0.0, -100.0), 0.0), None)
    want = 0.05 * M * G
    assert cmd.lift_clamped and abs(cmd.f - want) < 1e-12, f"f = {cmd.f!r} (expected {want}), flag {cmd.lift_clamped}"


def test_voltage_saturation_flagged():
    ctl = Backstepping(P)
    ref = Reference.hold((0.0, 0.0, 50.0), 0.0)
    ctl.step(hover_input(), Reference.hold((0.0, 0.0, 1.0), 0.0))  # Ω_d(k−1) = Ω_h
    cmd = ctl.step(hover_input(), ref)  # Ω_d jumps up: Ω̇_d ≈ 1e4 rad/s² → far above 24 V
    assert all(cmd.saturated) and cmd.u_volts == (24.0,) * 4, f"u = {cmd.u_volts}, saturated {cmd.saturated}"
    cmd = ctl.step(hover_input(), Reference.hold((0.0, 0.0, 1.0), 0.0))  # Ω_d drops back: below 0 V
    assert all(cmd.saturated) and cmd.u_volts == (0.0,) * 4, f"u = {cmd.u_volts}, saturated {cmd.saturated}"
    assert ctl.saturated_samples == 2 and ctl.saturated_count == [2, 2, 2, 2], (
        f"saturated_samples {ctl.saturated_samples}, per motor {ctl.saturated_count}, expected 2 and [2, 2, 2, 2]"
    )
    ctl.reset()
    assert ctl.omega_d_prev is None and ctl.saturated_samples == 0 and ctl.steps == 0, "reset must clear state"


def test_compute_is_side_effect_free():
    ctl = Backstepping(P)
    x = ControlInput((0.1, 0.2, 0.9), (0.1, 0.0, -0.1), (0.05, -0.02, 0.3), (0.1, 0.2, 0.3), (440.0, 441.0, 442.0, 443))
    ref = Reference((0.0, 0.0, 1.0), (0.0, 0.1, 0.0), (0.0, 0.0, 0.1), 0.2, 0.1, 0.0)
    a = ctl.compute(x, ref, (441.0,) * 4)
    b = ctl.compute(x, ref, (441.0,) * 4)
    assert a == b and ctl.omega_d_prev is None and ctl.steps == 0, f"compute changed state: {a} vs {b}"


def test_coherent_parameters_change_only_the_yaw_allocation():
    ctl = Backstepping(load_params("coherent"))
    osq = ctl.allocate((0.0, 0.0, 0.01), M * G)
    d = 5.626e-5 * 0.005
    back = mix_forward(osq, d=d)
    assert abs(back[2] - 0.01) < 1e-12 and abs(back[3] - M * G) < 1e-9, f"coherent (8)∘(42) = {back}"


def test_config_and_gain_validation():
    for kwargs, name in [({"variant": "fast"}, "variant"), ({"gyro": "up"}, "gyro"), ({"Ts": 0.0}, "Ts"),
                         ({"tilt_limit_rad": 2.0}, "tilt_limit_rad"), ({"min_lift_fraction": 0.0}, "min_lift_fraction"),
                         ({"acc_feedforward": 1}, "acc_feedforward")]:
        with pytest.raises(ValueError, match=name):
            ControllerConfig(**kwargs)
    for kwargs, name in [({"A_xi1": (1.0, 1.0)}, "A_xi1"), ({"A_eta2": (8.0, -8.0, 8.0)}, "A_eta2"),
                         ({"A_m1": (0.04,) * 3}, "A_m1"), ({"A_m2": "abc"}, "A_m2")]:
        with pytest.raises(ValueError, match=name):
            ControllerGains(**kwargs)
    g = ControllerGains(A_xi1=[2, 2, 2])
    assert g.A_xi1 == (2.0, 2.0, 2.0), f"gains coerced to a float tuple, got {g.A_xi1!r}"
    with pytest.raises(ValueError, match="rotor.d"):
        Backstepping(P.replace(rotor={"d": 0.0}))


def test_reaction_yaw_allocation_balances_drag_and_rotor_reaction():
    """yaw_allocation="reaction": the drag torque of the new Ω_d plus the motors' reaction to the commanded
    rotor acceleration, d Σ(−s_i)Ω²_d,i − I_r Σ s_i (Ω_d,i − Ω_d,i,prev)/T_s, equals the attitude law's T₃
    (to the linearisation's second order), and the first sample (no Ω_d,prev) is the paper's allocation."""
    import math

    from qsim.control import ControllerConfig
    from qsim.control.backstepping import PositionOutput

    p = load_params("coherent")
    paper = Backstepping(p, ControllerConfig())
    react = Backstepping(p, ControllerConfig(yaw_allocation="reaction"))
    wh = p.hover_speed
    x = ControlInput((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (wh,) * 4)
    pos = PositionOutput(p.vehicle.m * p.vehicle.g, 0.0, 0.0, 0.0, 0.0, 0.0, False, False)
    T = (0.0, 0.0, 2e-3)
    first_p, first_r = paper.rotor_law(x, pos, T, None), react.rotor_law(x, pos, T, None)
    assert first_p.omega_d == first_r.omega_d, (first_p.omega_d, first_r.omega_d)
    prev = (wh,) * 4
    cmd = react.rotor_law(x, pos, T, prev)
    s = (1, -1, 1, -1)
    od = cmd.omega_d
    drag = p.rotor.d * sum(-si * w * w for si, w in zip(s, od))
    reaction = -p.rotor.Ir * sum(si * (w - q) for si, w, q in zip(s, od, prev)) / 0.01
    assert drag + reaction == pytest.approx(T[2], rel=1e-4), (drag, reaction, T[2])
    # the drag is asked for the low-passed T₃: D = T₃/(1 + β), β = I_r/(2 d Ω̄ T_s)
    beta = p.rotor.Ir / (2 * p.rotor.d * math.sqrt(pos.f / (4 * p.rotor.b)) * 0.01)
    assert drag == pytest.approx(T[2] / (1 + beta), rel=1e-4), (drag, T[2] / (1 + beta))
    # the paper's law asks the drag for all of T₃, and its reaction comes on top
    cmd_p = paper.rotor_law(x, pos, T, prev)
    drag_p = p.rotor.d * sum(-si * w * w for si, w in zip(s, cmd_p.omega_d))
    assert drag_p == pytest.approx(T[2], rel=1e-9), drag_p
