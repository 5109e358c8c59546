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
