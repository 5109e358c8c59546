"""qsim analyze: the closed loop linearised on the physics through the blocks' protocols (qsim.analysis).

The proofs: the generic matrix reproduces the coherent set's yaw instability that the hand-derived yaw-channel
model (tests.oracles.yaw_channel) and MuJoCo runs give, finds the other loops stable, and predicts a MuJoCo run
from a perturbed trim period by period (the whole matrix, not only its dominant eigenvalue)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import qsim
from qsim.analysis import linearize, modes, trim_scenario
from qsim.cli import main
from qsim.closed_loop import ClosedLoop
from tests.oracles.yaw_channel import dominant_eigenvalue
from qsim.params import load_params
from qsim.scenario_lookup import load_scenario


def _point(params="paper", law="paper", **extra):
    law = {"controller_settings.yaw_allocation": law} if extra.get("controller", "backstepping") == "backstepping" else {}
    return load_scenario("point").with_overrides({"params": params, **law, **extra}, variants=())


@pytest.mark.parametrize("params, law", [("coherent", "paper"), ("coherent", "reaction"), ("paper", "paper"),
                                         ("paper", "reaction")])
def test_the_generic_loop_reproduces_the_yaw_channel_and_its_verdict(params, law):
    """coherent + the paper's rotor law: dominant eigenvalue −3.0795 per sample (the hand model's; MuJoCo's run
    −3.07946), a yaw mode of the rotor speeds; every other pair is stable."""
    lin = linearize(_point(params, law))
    lam = lin.dominant()
    if (params, law) == ("coherent", "paper"):
        assert lam.real == pytest.approx(-3.0795, abs=1e-3) and abs(lam.imag) < 1e-9, lam
        hand = dominant_eigenvalue(load_params(params), law=law, substeps=10)
        assert lam.real == pytest.approx(hand.real, abs=1e-4), (lam, hand)
        top = modes(lin)[0]
        assert top["mode"].startswith("yaw") and top["alternating"], top
        assert not lin.stable
    else:
        assert lin.stable and lin.spectral_radius < 0.995, (params, law, lin.spectral_radius)
    assert lin.residual < 1e-10  # the hover trim is an equilibrium of the sampled loop


@pytest.mark.parametrize("params, periods, tol", [("paper", 20, 1e-3), ("coherent", 6, 5e-3)])
def test_the_matrix_predicts_a_mujoco_run_from_a_perturbed_trim(params, periods, tol):
    """x_k − x* = A^k (x_0 − x*) for a small perturbation of every state, on the real loop (MuJoCo): paper set 20
    periods (measured 2.4e-5 of the state's size), coherent set 6 periods, while the perturbation grows ×3.08 per
    period (measured 4.7e-4, the nonlinearity as it grows 730-fold)."""
    sc = _point(params)
    lin = linearize(sc)
    d = np.random.default_rng(3).standard_normal(len(lin.x_trim)) * 1e-5 * lin.scales
    x0 = lin.x_trim + d
    loop = ClosedLoop.at_period_start(trim_scenario(sc, duration=1.0), 0)
    loop.plant.reset(position=x0[0:3], rpy=x0[3:6], velocity=x0[6:9], body_rates=x0[9:12], rotor_speeds=x0[12:16])
    loop.controller.omega_d_prev = tuple(x0[16:20])
    loop.start()
    pred = d.copy()
    for _ in range(periods):
        assert loop.step()
        pred = lin.A @ pred
    s = loop.state
    got = np.concatenate([s.position_W, s.rpy, s.velocity_W, s.omega_B, s.rotor_speeds, loop.controller.omega_d_prev])
    err = np.max(np.abs(got - lin.x_trim - pred) / lin.scales) / np.max(np.abs(pred) / lin.scales)
    assert err < tol, err


def test_any_controller_through_its_protocol_and_hidden_state_refused():
    """SE(3) and the PD example (both declare their Ω_d state) are stable at hover; a controller that keeps the
    mixer's state without declaring it is refused, not linearised wrongly."""
    for ctrl in ("se3", "examples.pd:PDController"):
        lin = linearize(_point(controller=ctrl))
        assert lin.stable and "Omega_d1" in lin.names, (ctrl, lin.spectral_radius)

    from examples.pd import PDController

    class Hidden(PDController):
        omega_d_prev = None  # shadows the declaration: the mixer's Ω_d is hidden

    qsim.register_controller("hidden-state-test", Hidden)
    with pytest.raises(ValueError, match="keeps a state between samples it does not declare"):
        linearize(_point(controller="hidden-state-test"))


def test_cli_reports_the_eigenvalue_and_the_verdict(tmp_path, capsys):
    f = tmp_path / "a.json"
    assert main(["analyze", "point", "--params", "coherent", "--estimator", "off", "--json", str(f)]) == 1
    out = capsys.readouterr().out
    assert "-3.079" in out and "UNSTABLE" in out.splitlines()[-2], out
    doc = json.loads(f.read_text())
    assert doc["eigenvalues"][0][0] == pytest.approx(-3.0795, abs=1e-3) and doc["eigenvalues"][0][1] == 0.0
    assert doc["modes"][0]["mode"].startswith("yaw") and not doc["stable"]
    assert main(["analyze", "point", "--params", "coherent", "--set", "controller_settings.yaw_allocation=reaction"]) == 0
    assert "STABLE" in capsys.readouterr().out
    # estimator on, the coherent set: the yaw mode grows from the trim's round-off while the covariances settle
    assert main(["analyze", "point", "--params", "coherent", "--estimator", "on", "--settle", "5"]) == 1
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1].startswith("UNSTABLE: the loop left its hover trim"), out


def test_a_plugin_estimator_is_linearised_through_its_declared_state_and_a_hidden_one_refused():
    """examples/alpha_beta.py declares its 15 states (get_state/set_state): the loop flying it is linearised (its
    states named est_*, the A² check passing); the same filter without the declaration keeps a state the tool
    cannot see, and is refused instead of linearised wrongly."""
    from examples.alpha_beta import AlphaBeta

    sc = _point(estimator="examples.alpha_beta:AlphaBeta")
    lin = linearize(sc, settle_s=2.0)
    assert lin.stable and sum(n.startswith("est_ab_") for n in lin.names) == 15, lin.names

    class Hidden(AlphaBeta):
        get_state = set_state = None

    qsim.register_estimator("hidden-alpha-beta-test", Hidden)
    with pytest.raises(ValueError, match="keeps a state between samples it does not declare"):
        linearize(_point(estimator="hidden-alpha-beta-test"), settle_s=2.0)


def test_cli_margins_figures_and_json(tmp_path, capsys):
    """--margins prints a line per motor (gain, phase, delay, disk), --delay-margin the motor link's, --plots
    writes the eigenvalue map and a Bode/Nyquist figure per break, --json carries them."""
    f = tmp_path / "m.json"
    assert main(["analyze", "point", "--controller", "se3", "--margins", "--delay-margin", "--plots",
                 str(tmp_path / "figs"), "--json", str(f)]) == 0
    out = capsys.readouterr().out
    assert out.count("phase ") == 4 and "delay margin of the motor link" in out and "167 ms" in out, out
    doc = json.loads(f.read_text())
    assert [m["where"] for m in doc["margins"]] == ["motor1", "motor2", "motor3", "motor4"]
    assert doc["margins"][0]["gain_upper"] == pytest.approx(2.81, abs=0.01)
    assert doc["motor_link_delay_margin"]["delay_margin_s"] == pytest.approx(0.167)
    figs = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert len(figs) == 5 and figs[0] == "point_eigenvalues.png" and all(p.endswith(".png") for p in figs), figs


@pytest.mark.parametrize("argv, field", [
    (["--set", "precision=float32"], "precision"),
    (["--at", "100"], "--at"),
    (["--at", "nan"], "--at"),
    (["--settle", "-1", "--estimator", "on"], "--settle"),
    (["--set", "params.vehicle.m=3.0"], "saturated"),
    (["--set", "links.motors=can"], "links.motors.framing"),
    (["--set", "links.motors=serial"], "links.motors.jitter_s"),
    (["--estimator", "on", "--set", "sensors.vision.dropout_prob=0.1"], "sensors.vision: expected no dropouts"),
])
def test_what_it_cannot_linearise_is_one_line_exit_2(argv, field, capsys):
    """Bad input: a trim the vehicle cannot hold (the hover voltage of a 3 kg vehicle is beyond u_max), a time
    outside the run, what finite differences cannot take (float32, CAN's float32 frames, a link's jitter, a
    camera's dropouts): one line naming it, exit 2."""
    assert main(["analyze", "point", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err


def test_a_plugin_that_fails_while_the_loop_flies_is_a_crashed_verdict(capsys):
    """A controller plugin that raises on its fourth call: qsim analyze ends with its verdict (CRASHED, the
    plugin's reason, exit 1), as qsim run does, not with an unstable trim or a traceback; the same with the
    estimator on (the loop flown in a forked copy)."""
    from examples.pd import PDController

    class Raises(PDController):
        calls = 0

        def step(self, state, ref):
            Raises.calls += 1
            if Raises.calls > 3:
                raise RuntimeError("boom")
            return super().step(state, ref)

    qsim.register_controller("raises-test", Raises)
    for extra in ([], ["--estimator", "on", "--settle", "5"]):
        Raises.calls = 0
        assert main(["analyze", "point", "--controller", "raises-test", *extra]) == 1
        out = capsys.readouterr().out.strip().splitlines()
        assert out[-1].startswith("CRASHED: controller Raises raised RuntimeError: boom"), out


def test_a_plugin_whose_step_is_not_deterministic_is_refused():
    """A controller that adds noise of its own (not from the run's seed) gives two results from the same state."""
    from examples.pd import PDController

    class Noisy(PDController):
        def step(self, state, ref):
            out = super().step(state, ref)
            return tuple(u + 1e-3 * os.urandom(1)[0] / 255
                         for u in (out.u_volts if hasattr(out, "u_volts") else out))

    qsim.register_controller("noisy-step-test", Noisy)
    with pytest.raises(ValueError, match="two different results; expected blocks whose step is deterministic"):
        linearize(_point(controller="noisy-step-test"))


# ------------------------------------------------------------------------------------------- the broken loop
@pytest.mark.parametrize("controller, where, estimator", [
    ("backstepping", "motor1", False), ("se3", "motor3", False), ("backstepping", "vision:x", True),
    ("backstepping", "motor2", True)])
def test_the_broken_loop_closes_to_the_loop_and_its_margins_agree(controller, where, estimator):
    """The lifted break (A_o, B, C, D) closed (w = y) is the loop's own matrix, to the finite differences' error;
    the gain margin from the eigenvalues equals the Nyquist plot's (−1/L where ∠L = −180°); the phase margin's
    delay d = PM/ω_c lies between the largest stable and the smallest unstable whole-sample delay inserted at the
    break (shift states in the lifted model); the disk margin's gain and phase ranges lie within the gain and
    phase margins (a disk is a subset of each axis)."""
    from qsim.analysis import broken_loop, frequency_response, margins

    sc = _point(controller=controller, estimator=estimator)
    lin = linearize(sc, settle_s=60.0)
    bl = broken_loop(sc, where, lin=lin, settle_s=60.0)
    assert np.max(np.abs(bl.closed(1.0) - lin.A) / lin.scales[:, None]) < 1e-5
    m = margins(bl)
    assert m["gain_upper"] > 1.2
    if bl.samples > 1:  # motor at the control rate with vision every 4 periods: gain margins only
        assert m["phase_margin_deg"] is None and "periodic" in m["note"]
        return
    th = np.linspace(1e-4, np.pi, 200001)
    L = frequency_response(bl, th)
    cross = np.nonzero(np.diff(np.sign(L.imag)) != 0)[0]  # ∠L = ±180° or 0 between two grid points (or at θ = π)
    at = [i if abs(L.imag[i]) < abs(L.imag[i + 1]) else i + 1 for i in cross] + [len(th) - 1]  # L(−1) is real
    gm_nyquist = min(-1.0 / L.real[i] for i in at if L.real[i] < 0 and -1.0 / L.real[i] > 1.0)
    assert gm_nyquist == pytest.approx(m["gain_upper"], rel=1e-3)
    d = m["delay_margin_s"] / bl.T  # in samples of the break

    def rho_delay(n):  # n samples of delay at the break: w_k = y_{k−n}
        N = len(bl.A_o)
        A = np.zeros((N + n, N + n))
        A[:N, :N] = bl.A_o
        A[:N, N + n - 1] = bl.B[:, 0]
        A[N, :N] = bl.C[0]
        for j in range(1, n):
            A[N + j, N + j - 1] = 1.0
        return np.max(np.abs(np.linalg.eigvals(A)))

    assert bl.D[0, 0] == 0.0 or abs(bl.D[0, 0]) < 1e-9
    assert rho_delay(int(np.floor(d))) < 1.0 < rho_delay(int(np.floor(d)) + 1), d
    assert m["disk_gain"][1] <= m["gain_upper"] * (1 + 1e-6) and m["disk_phase_deg"] <= m["phase_margin_deg"] + 1e-6


@pytest.mark.parametrize("latency", [None, {"sensors.vision.latency_s": 0.04}, {"links.vision.latency_s": 0.05}])
def test_with_the_estimator_on_the_matrix_predicts_the_loop_period_by_period(latency):
    """Estimator on (IMU 100 Hz, vision 25 Hz: the common period is 4 control periods; 48 states: the plant's and
    the voltages it holds, which the accelerometer reads at the next instant, the rotor law's Ω_d, both EKFs'
    means, the ω̂ EKF2 holds and the held IMU sample): a perturbation of every state at the trim, flown 25 common
    periods (1 s) on MuJoCo through the real loop, is A^25 of it, within 1e-3 of its size (measured 8.2e-5; the
    covariances evolve as they do in the loop: the matrix freezes them). With a camera latency (the sensor's own,
    or a vision link's) the cascade fuses each frame late by rewinding and replaying: the history it can still
    rewind to, the frames in the sensor's buffer or on the link are states too, and the same prediction holds."""
    from qsim.analysis import set_state_vector, state_vector

    sc = _point(estimator=True, **(latency or {}))
    lin = linearize(sc, settle_s=60.0)
    assert lin.periods == 4 and lin.stable
    if latency is None:
        assert len(lin.names) == 48
    else:
        assert any(n.startswith("est_h") for n in lin.names)
        assert any("buffer" in n or "vision_link" in n for n in lin.names), lin.names
    import dataclasses

    pt = dataclasses.replace(lin.point, _base=None)
    pt.sc = dataclasses.replace(pt.sc, duration=pt.sc.duration + 30 * pt.N * pt.sc.control_dt)
    d = np.random.default_rng(7).standard_normal(len(lin.x_trim)) * 1e-5 * lin.scales
    loop = dataclasses.replace(pt, plant=None).loop()  # each with a plant of its own
    set_state_vector(loop, lin.x_trim + d)
    ref = dataclasses.replace(pt, plant=None).loop()
    set_state_vector(ref, lin.x_trim)
    pred = d.copy()
    for j in range(1, 26):
        loop.fly_to(pt.k0 + j * pt.N)
        ref.fly_to(pt.k0 + j * pt.N)
        pred = lin.A @ pred
    got = state_vector(loop)[0] - state_vector(ref)[0]
    err = np.max(np.abs(got - pred) / lin.scales) / np.max(np.abs(pred) / lin.scales)
    assert err < 1e-3, err


def test_a_point_of_a_run_at_hover_linearises_as_the_trim():
    """--at: the run of point flown 6 s (it has reached its waypoint and holds it) linearised there gives the
    trim's eigenvalues (measured 6e-4 apart): the frozen-time path and the trim path agree where they should."""
    sc = _point()
    trim = np.sort_complex(linearize(sc).eigenvalues)
    at = np.sort_complex(linearize(sc, at=6.0).eigenvalues)
    assert np.max(np.abs(at - trim)) < 2e-3, np.max(np.abs(at - trim))


def _perturbed_trim(sc, size: float, rotors: float, omega_d: bool = False):
    """A loop of the trim scenario ``sc`` at its first control instant, the plant's position, angles, velocities and
    rates moved by ``size`` (normal draws, seed 5) and its rotor speeds by ``rotors`` of Ω_h; (loop, Ω_h, waypoint)."""
    loop = ClosedLoop.at_period_start(sc, 0)
    hover = sc.plant_params().hover_speed
    rng = np.random.default_rng(5)
    wp = sc.waypoints[0]
    x0 = np.array([*wp[:3], 0, 0, wp[3], 0, 0, 0, 0, 0, 0]) + rng.standard_normal(12) * size
    om = hover * (1 + rng.standard_normal(4) * rotors) if rotors else (hover,) * 4
    loop.plant.reset(position=x0[0:3], rpy=x0[3:6], velocity=x0[6:9], body_rates=x0[9:12], rotor_speeds=om)
    if omega_d:
        loop.controller.omega_d_prev = (sc.controller_params().hover_speed,) * 4
    return loop.start(), hover, wp


def _grows_with_latency(sc0, latency: float, seconds: float = 20.0) -> bool:
    """A MuJoCo run of sc0's trim with the motor link's latency, from a 1e-3 perturbation of position, angles,
    velocities and rates: unstable when its deviation over the last 2 s exceeds that of the 2 s before or of the
    first 2 s (by then
    the slowest mode is what is left: near the margin it is 1e-3 of the start, so a window at the start would see
    the decaying fast modes instead)."""
    import dataclasses

    Ts = sc0.control_dt
    n = int(round(seconds / Ts))
    sc = trim_scenario(dataclasses.replace(sc0, links={"motors": {"latency_s": latency}}), duration=(n + 5) * Ts)
    loop, hover, wp = _perturbed_trim(sc, 1e-3, rotors=0.0)
    dev = []
    for _ in range(n):
        if not loop.step():
            return True
        s = loop.state
        dev.append(max(np.max(np.abs(s.position_W - wp[:3])), np.max(np.abs(s.rpy[:2])), abs(s.rpy[2] - wp[3])))
    dev = np.array(dev)
    # growing at the end (the slowest mode is what is left after 16 s), or grown beyond the start (far past the
    # margin the motors saturate into a limit cycle that no longer grows)
    return dev[-200:].max() > min(dev[-400:-200].max(), dev[:200].max())


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["backstepping", "se3"])
def test_the_predicted_delay_margin_of_the_motor_link_is_a_bisection_on_mujoco(controller):
    """Proof (b): the motor link's latency at which the linearised loop (its messages in flight as shift states)
    becomes unstable, against a bisection of the same latency on MuJoCo runs (does a 1e-3 perturbation from hover
    grow over 20 s), within 10 %. Measured (2026-12-24): backstepping 215 ms predicted, MuJoCo's deviation decays at
    205 ms and grows at 215 ms; SE(3) 167 ms predicted, MuJoCo's decays at 166 ms, holds at 167 ms and grows at 170
    ms."""
    from qsim.analysis import link_delay_margin

    sc0 = _point(controller=controller)
    predicted = link_delay_margin(sc0)["delay_margin_s"]
    lo, hi = 0.5 * predicted, 2.0 * predicted
    assert _grows_with_latency(sc0, hi) and not _grows_with_latency(sc0, lo)
    while hi - lo > 0.002:
        mid = round(0.5 * (lo + hi), 3)
        lo, hi = (lo, mid) if _grows_with_latency(sc0, mid) else (mid, hi)
    assert hi == pytest.approx(predicted, rel=0.10), (predicted, lo, hi)


def _grows(sc0, k, u0, periods=600):
    """A MuJoCo run with gain k on motor 1, from the trim perturbed by 1e-4 (angles, rates, positions) and 1e-4 Ω_h:
    unstable when the deviation over its last 50 periods exceeds that of its first 5."""
    from qsim.analysis import gain_on_motor

    sc = trim_scenario(gain_on_motor(sc0, 1, k, u0), duration=(periods + 5) * sc0.control_dt)
    loop, hover, wp = _perturbed_trim(sc, 1e-4, rotors=1e-4, omega_d=True)
    dev = []
    for _ in range(periods):
        if not loop.step():
            return True
        s = loop.state
        dev.append(max(np.max(np.abs(s.rpy[:2])), np.max(np.abs(s.omega_B)),
                       np.max(np.abs(s.rotor_speeds - hover)) / hover))
    return max(dev[-50:]) > max(dev[:5])


@pytest.mark.parametrize("controller", ["backstepping", "se3"])
def test_the_predicted_gain_margin_at_motor_1_is_a_bisection_on_mujoco(controller):
    """The loop-at-a-time gain margin at motor 1 (bisection on the linearised loop's spectral radius) against a
    bisection of the same gain on MuJoCo runs (does a 1e-4 perturbation from hover grow over 6 s): within 10 %.
    Measured: backstepping 6.27 predicted, 6.34 on MuJoCo; SE(3) 2.81 and 2.84."""
    from qsim.analysis import gain_margins, trim_command

    sc0 = _point(controller=controller)
    predicted = gain_margins(sc0, 1)["upper"]
    u0 = float(trim_command(sc0)[0])
    lo, hi = 1.0, 12.0
    assert _grows(sc0, hi, u0) and not _grows(sc0, lo, u0)
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _grows(sc0, mid, u0) else (mid, hi)
    measured = 0.5 * (lo + hi)
    assert measured == pytest.approx(predicted, rel=0.10), (predicted, measured)


def test_the_yaw_stability_map_from_the_generic_loop_predicts_every_mujoco_outcome():
    """campaigns/yaw_stability.toml's 60 points (rotor d × yaw gains, the paper's rotor law), each flown 8 s on
    MuJoCo: a run diverges (its motors saturate, or its tracking fails: an unstable yaw mode grows into a saturated
    limit cycle, 48 % saturated at d = 8e-7, |λ| = 1.067, with a 0.31 m error that alone would pass) exactly where
    the generic linearisation's spectral radius exceeds 1 (the map redrawn from qsim.analysis instead of the
    hand-derived yaw channel, campaigns/yaw_stability_map.py's outcome rule)."""
    import tomllib
    from pathlib import Path

    spec = tomllib.loads((Path(__file__).resolve().parents[2] / "campaigns" / "yaw_stability.toml").read_text())
    ds, gains = (s["values"] for s in spec["sweep"])
    base = load_scenario("point").with_overrides({"duration": 8.0, "estimator": False}, variants=())
    wrong, unstable = [], 0
    for d in ds:
        for g in gains:
            sc = base.with_overrides({"params.rotor.d": d, "controller_settings.yaw_gains": g})
            rho = linearize(sc).spectral_radius
            m = qsim.simulate(sc).metrics
            failed = bool(m["tracking_failed"]) or m["saturation_fraction"] > 0.0
            unstable += rho > 1.0
            if failed != (rho > 1.0):
                wrong.append((d, g, rho, failed))
    assert not wrong, wrong
    assert 10 <= unstable <= 50, unstable  # the map has both sides
