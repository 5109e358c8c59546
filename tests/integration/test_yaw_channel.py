"""Why the `coherent` set diverges on MuJoCo with the paper's rotor law, proved by the mechanism.

The linearised sampled-data yaw loop (``tests/oracles/yaw_channel.py``: plant with the rotors' reaction,
motor model (14), the rotor law (40) with its backward-difference Ω̇_d, the attitude law's yaw gains, the
zero-order hold) predicts a per-sample growth ratio; a MuJoCo run of the whole vehicle from a tiny yaw-rate
perturbation shows it. The two are independent: one is a 4×4 matrix built from Table 2 and 3, the other the
multibody simulation of the MJCF with the nonlinear controller.
"""

from __future__ import annotations

import numpy as np
import pytest

from qsim import load_params, simulate
from tests.oracles.yaw_channel import dominant_eigenvalue, reaction_time_constant, yaw_channel_matrix
from qsim.plant import MujocoPlant
from qsim.runner import load_scenario

EPS = 1e-9  # rad/s: initial yaw rate, small enough that the motors stay far from saturation for 0.2 s
# (the diverging run's voltage swing reaches ≈ 2 V there; hover is 17.2 V of 0…24 V)


def _mujoco_yaw_error(params: str, law: str, duration: float = 0.2) -> np.ndarray:
    sc = load_scenario("point").with_overrides({
        "params": params, "estimator": False, "duration": duration, "waypoints": [[0, 0, 0, 0]],
        "initial_body_rates": [0, 0, EPS], "controller_settings.yaw_allocation": law})
    r = simulate(sc)
    return r["rpy"][:, 2] - r["ref_yaw"]


def _linear_yaw_error(params: str, law: str, n: int) -> np.ndarray:
    """The same run on the linear model: x₀ = (0, ε, 0, T₃(x₀)/(8 d Ω_h)): at the first sample the controller
    has no previous Ω_d, so Ω̇_d = 0 and both laws ask the drag for T₃ (its memory equals its first command)."""
    p = load_params(params)
    A = yaw_channel_matrix(p, law=law)
    x = np.array([0.0, EPS, 0.0, 0.0])
    x[3] = yaw_channel_matrix(p, law="paper")[3] @ x
    out = np.empty(n)
    for k in range(n):
        out[k] = x[0]
        x = A @ x
    return out


def test_reaction_time_constants_of_both_sets():
    # c = I_r / (2 d Ω_h): 5.626e-5 / (2 · 1.759e-6 · 441.6) and the same with d = 2.813e-7
    c_paper, c_coh = reaction_time_constant(load_params("paper")), reaction_time_constant(load_params("coherent"))
    wh = (1.4 * 9.81 / (4 * 1.759e-5)) ** 0.5
    assert c_paper == pytest.approx(5.626e-5 / (2 * 1.759e-6 * wh), rel=1e-12), c_paper
    assert 0.035 < c_paper < 0.037 and 0.22 < c_coh < 0.23, (c_paper, c_coh)


def test_open_loop_yaw_acceleration_has_the_sign_of_the_drag_torque():
    """+1 V on rotors 2 and 4, −1 V on 1 and 3 from hover: the frame's first yaw acceleration is
    4 I_r k_u / (I_z − 4 I_r) > 0 on MuJoCo, the sign the drag torque then builds (the reaction acts with it)."""
    p = load_params("coherent")
    plant = MujocoPlant(p, 1e-3)
    plant.reset()
    uh = p.hover_voltage
    plant.step((uh - 1.0, uh + 1.0, uh - 1.0, uh + 1.0), 1e-3)
    r_dot = plant.state.omega_B[2] / 1e-3
    expected = 4 * p.rotor.Ir * p.rotor.k_u / (p.vehicle.Iz - 4 * p.rotor.Ir)
    assert expected == pytest.approx(1.36, abs=0.01), expected
    assert r_dot == pytest.approx(expected, rel=0.01), (r_dot, expected)


@pytest.mark.parametrize("params, law", [("coherent", "paper"), ("paper", "paper"),
                                         ("coherent", "reaction"), ("paper", "reaction")])
def test_linear_yaw_model_predicts_the_mujoco_run(params, law):
    """Whole trajectories agree: the linear model's ψ_k against MuJoCo's, sample by sample."""
    mj = _mujoco_yaw_error(params, law)
    lin = _linear_yaw_error(params, law, len(mj))
    # growth ratio of the MuJoCo run over its last 10 samples vs the dominant eigenvalue
    lam = dominant_eigenvalue(load_params(params), law=law)
    if params == "coherent" and law == "paper":
        d = np.diff(mj)
        measured = np.median(d[-6:] / d[-7:-1])  # after the other modes have died out (samples 13-19)
        assert lam.real == pytest.approx(-3.0795, abs=5e-4) and abs(lam.imag) < 1e-9, lam
        assert measured == pytest.approx(lam.real, rel=2e-3), (measured, lam)
    else:
        assert abs(lam) < 1.0, (params, law, lam)
    # sample by sample, relative to the run's largest excursion: measured 3e-6 to 7e-6 (the second-order
    # terms of a 1e-9 rad/s perturbation and MuJoCo's rotor-frame couplings the model leaves out); the
    # unstable run grows by 10^6 in these 20 samples and still matches
    scale = np.max(np.abs(mj))
    err = np.max(np.abs(mj - lin)) / scale
    assert err < 1e-4, (params, law, err, scale)


def test_the_paper_law_diverges_only_above_a_reaction_gain():
    """The gain of the delayed acceleration feedback grows with c k_b: the paper's law goes unstable as d
    falls (c = I_r/(2 d Ω_h) grows) with Table 3's gains, with one boundary between the two sets, and lower yaw gains (2, 1.5) bring the coherent set back; the
    reaction-aware allocation is stable over the whole range."""
    base = load_params("paper")
    ds = np.geomspace(2.0e-7, 2.0e-6, 25)
    mods = [abs(dominant_eigenvalue(base.replace(rotor={"d": d}))) for d in ds]
    react = [abs(dominant_eigenvalue(base.replace(rotor={"d": d}), law="reaction")) for d in ds]
    unstable = [m > 1 for m in mods]
    k = unstable.index(False)
    assert k > 0 and not any(unstable[k:]), mods  # one boundary in d
    d_star = ds[k]
    assert 2.813e-7 < d_star < 1.759e-6, d_star  # coherent below it, paper above
    assert max(react) < 1, react
    coh = load_params("coherent")
    assert abs(dominant_eigenvalue(coh, yaw_gains=(2.0, 1.5))) < 1


@pytest.mark.slow
def test_stability_map_campaign_agrees_with_the_predicted_boundary(tmp_path):
    """campaigns/yaw_stability.toml: 60 MuJoCo runs over d × yaw gains; every outcome (flies / diverges)
    on the side of the boundary |λ| = 1 the linear model puts it (the script exits 1 on a disagreement)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "campaigns" / "yaw_stability_map.py"
    spec = importlib.util.spec_from_file_location("yaw_stability_map", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    fig = tmp_path / "map.png"
    assert mod.main(["--out", str(tmp_path / "ys"), "--workers", "1", "--figure", str(fig)]) == 0
    assert fig.stat().st_size > 10_000
