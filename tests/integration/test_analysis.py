"""qsim analyze: the closed loop linearised on the physics through the blocks' protocols (qsim.analysis).

The proofs: the generic matrix reproduces the coherent set's yaw instability that the hand-derived yaw-channel
model (qsim.control.yaw_channel) and MuJoCo runs give, finds the other loops stable, and predicts a MuJoCo run
from a perturbed trim period by period (the whole matrix, not only its dominant eigenvalue)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import qsim
from qsim.analysis import linearize, modes, trim_scenario
from qsim.cli import main
from qsim.closed_loop import ClosedLoop
from qsim.control.yaw_channel import dominant_eigenvalue
from qsim.params import load_params
from qsim.scenario_lookup import load_scenario


def _point(params="paper", law="paper", **extra):
    law = {"controller_settings.yaw_allocation": law} if "controller" not in extra else {}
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
    assert main(["analyze", "point", "--estimator", "on"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "estimator" in err[0], err


def _grows(sc0, k, u0, periods=600):
    """A MuJoCo run with gain k on motor 1, from the trim perturbed by 1e-4 (angles, rates, positions) and 1e-4 Ω_h:
    unstable when the deviation over its last 50 periods exceeds that of its first 5."""
    from qsim.analysis import gain_on_motor

    sc = trim_scenario(gain_on_motor(sc0, 1, k, u0), duration=(periods + 5) * sc0.control_dt)
    loop = ClosedLoop.at_period_start(sc, 0)
    hover = sc.plant_params().hover_speed
    rng = np.random.default_rng(5)
    wp = sc.waypoints[0]
    x0 = np.array([*wp[:3], 0, 0, wp[3], 0, 0, 0, 0, 0, 0]) + rng.standard_normal(12) * 1e-4
    loop.plant.reset(position=x0[0:3], rpy=x0[3:6], velocity=x0[6:9], body_rates=x0[9:12],
                     rotor_speeds=hover * (1 + rng.standard_normal(4) * 1e-4))
    loop.controller.omega_d_prev = (sc.controller_params().hover_speed,) * 4
    loop.start()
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
