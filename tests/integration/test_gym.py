"""qsim.gym: the Gymnasium environment qsim/Quadrotor-v0 on ClosedLoop. Gymnasium's own checker passes, the vector
envs run copies, the built-in controller's voltages flown through the environment give simulate()'s series bit for
bit, seeded resets are deterministic, a crash terminates and the duration truncates, and the example flies."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import qsim  # noqa: E402
from qsim.gym import ENV_ID, OBSERVATION, QuadrotorEnv  # noqa: E402
from qsim.runner import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
# the command columns only a controller that computes them fills (the action controller returns voltages only)
CONTROLLER_OWN = {"omega_d", "lift", "torques", "rpy_d"}


def _env_root():
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def test_check_env_passes_with_only_the_unbounded_observation_warnings():
    """gymnasium.utils.env_checker.check_env on the environment gymnasium.make builds (so with its spec: the
    close checks run too). Its only warnings are that the observation Box has infinite bounds (positions,
    velocities and rates are unbounded; a finite bound would be a made-up one)."""
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(ENV_ID, scenario="path", duration=0.5)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    msgs = [str(w.message) for w in caught]
    assert all("observation space m" in m and "infinity" in m for m in msgs), msgs
    env.close()


def test_make_by_module_path_after_import_gymnasium_alone():
    """gymnasium 1.x loads no plugin entry points; ``gymnasium.make("qsim.gym:qsim/Quadrotor-v0")`` imports
    qsim.gym (which registers the id) in a fresh interpreter that imported only gymnasium."""
    code = ("import gymnasium; env = gymnasium.make('qsim.gym:qsim/Quadrotor-v0', scenario='point', duration=0.1); "
            "obs, _ = env.reset(seed=0); print(env.spec.id, obs.shape, type(env.unwrapped).__name__)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_env_root(), cwd=ROOT,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["qsim/Quadrotor-v0", "(24,)", "QuadrotorEnv"], r.stdout


@pytest.mark.parametrize("kind", ["SyncVectorEnv", "AsyncVectorEnv"])
def test_vector_envs_run_copies(kind):
    """Two copies of the estimator-on path task, 0.1 s episodes: they step, reset automatically after the
    duration (gymnasium's next-step autoreset) and observe different sensor noise for different seeds."""
    cls = getattr(gymnasium.vector, kind)
    venv = cls([lambda: gymnasium.make(ENV_ID, scenario="path", duration=0.1)] * 2)
    try:
        obs, info = venv.reset(seed=[3, 4])
        assert obs.shape == (2, 24) and obs.dtype == np.float64
        assert not np.array_equal(obs[0], obs[1])  # different seeds: different estimator initial errors
        action = np.tile(QuadrotorEnv("path", duration=0.1).hover_action, (2, 1))
        ends = []
        for i in range(12):
            obs, reward, terminated, truncated, info = venv.step(action)
            assert obs.shape == (2, 24) and reward.shape == (2,) and np.all(np.isfinite(obs))
            assert not terminated.any()
            ends.append(bool(truncated.all()))
        assert ends.index(True) == 9  # step 10 reaches t = 0.1 s
        assert not any(ends[10:])
        obs, _ = venv.reset(seed=[3, 4])
        obs2, _ = venv.reset(seed=[3, 4])
        np.testing.assert_array_equal(obs, obs2)
    finally:
        venv.close()


@pytest.mark.parametrize("name", ["point", "path"])
def test_the_builtin_controllers_voltages_reproduce_simulate(name):
    """simulate() with the paper's backstepping controller (point: the true state; path: the estimator on,
    sensors and the EKF cascade), 2 s, seed 0; then the environment stepped with each sample's u_volts as an
    action. Every series of the environment's run equals simulate()'s bit for bit (assert_array_equal,
    tolerance 0): state, rotor speeds, voltages, saturation, the reference (the filter runs in the seam
    whatever the controller) and every est_* series; only the command columns the backstepping law computes and
    the action controller does not (Ω_d, lift, torques, attitude reference: NaN) are left out.

    The action round trip is exact: volts_to_action finds, for each voltage, the float64 action whose
    u_mid + a u_half is that voltage to the last bit (asserted per sample below; it exists for every voltage
    above u_mid / 2 = 6 V, and these runs hover at about 17 V)."""
    sc = load_scenario(name).with_overrides({"duration": 2.0}, variants=())
    res = qsim.simulate(sc, seed=0)
    env = QuadrotorEnv(sc, seed=0)
    env.reset(seed=0)
    U = res.series["u_volts"]
    for k in range(len(U)):
        a = env.volts_to_action(U[k])
        assert env.action_to_volts(a) == tuple(U[k]), k
        obs, reward, terminated, truncated, info = env.step(a)
        assert not terminated and truncated == (k == len(U) - 1)
    got = env.loop.result().series
    assert set(got) == set(res.series)
    compared = []
    for key, want in res.series.items():
        if key in CONTROLLER_OWN:
            assert np.isnan(got[key]).all(), key
            continue
        np.testing.assert_array_equal(got[key], want, err_msg=key)
        compared.append(key)
    assert {"position", "velocity", "rpy", "rotor_speeds", "u_volts", "ref_position", "saturated"} <= set(compared)
    if sc.estimator:
        assert {"est_position", "est_velocity", "est_rpy"} <= set(compared)


def _episode(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        out.append(env.step(a)[0])
    return np.array(out), env.loop.result().series["position"].copy()


def test_reset_with_a_seed_is_deterministic():
    """path (estimator on), 0.3 s: the same seed gives the same observations and the same trajectory for the
    same actions, bit for bit, also after another episode in between; another seed gives other observations
    (sensor noise, the estimator's sampled initial error); reset() without a seed after a seeded one draws the
    same loop seed each time."""
    env = QuadrotorEnv("path", duration=0.3)
    rng = np.random.default_rng(7)
    actions = np.clip(env.hover_action + 0.02 * rng.standard_normal((30, 4)), -1, 1)
    obs_a, pos_a = _episode(env, 5, actions)
    _episode(env, 6, actions)
    obs_b, pos_b = _episode(env, 5, actions)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(pos_a, pos_b)
    obs_c, _ = _episode(env, 6, actions)
    assert not np.array_equal(obs_a[0], obs_c[0])
    env.reset(seed=11)
    first, _ = env.reset()
    env.reset(seed=11)
    again, _ = env.reset()
    np.testing.assert_array_equal(first, again)
    # the constructor's seed is the first unseeded reset's
    np.testing.assert_array_equal(QuadrotorEnv("path", seed=5, duration=0.3).reset()[0], obs_a[0])


def test_a_crash_terminates():
    """Rotors 1 and 2 at u_max, 3 and 4 at u_min: the vehicle tips over; the tilt check ends the run
    (terminated, not truncated), the reward is −crash_penalty, the last observation is finite and in the
    observation space, and info names the crash."""
    env = gymnasium.make(ENV_ID, scenario="point", duration=3.0)
    env.reset(seed=0)
    for k in range(300):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 1.0, -1.0, -1.0]))
        if terminated or truncated:
            break
    assert terminated and not truncated, info
    assert k < 100 and "tilt" in info["crash"], info
    assert reward == -env.unwrapped.reward_weights["crash_penalty"]
    assert np.all(np.isfinite(obs)) and obs in env.observation_space
    assert env.unwrapped.loop.crash is not None
    env.close()


def test_the_duration_truncates():
    """point, duration 0.2 s = 20 control periods at the hover voltage: truncated at the 20th step, never
    terminated; the reward is the documented tracking cost (near 0 at hover at the start)."""
    env = QuadrotorEnv("point", duration=0.2)
    obs, info = env.reset(seed=0)
    assert info["t"] == 0.0 and info["crash"] is None
    flags = []
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(env.hover_action)
        flags.append((terminated, truncated))
        assert -1e-3 < reward <= 0.0
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    assert info["t"] == pytest.approx(0.2) and info["k"] == 20
    assert env.loop.done


def test_observation_layout_and_the_reference_it_measures_against():
    """The observation's parts (qsim.gym.OBSERVATION) are the estimate (or the truth with observe="truth") and
    its errors against the reference the next step flies: after the step, that row's ref_position is
    ξ_d = ζ − (ζ − ξ_d) of the observation (to round-off)."""
    assert sum(b - a for a, b, _ in OBSERVATION.values()) == 24
    env = QuadrotorEnv("path", duration=1.0)
    truth_env = QuadrotorEnv("path", duration=1.0, observe="truth")
    obs, _ = env.reset(seed=1)
    tobs, _ = truth_env.reset(seed=1)
    for k in range(40):
        est, s = env.loop.estimate, truth_env.loop.state
        np.testing.assert_array_equal(obs[0:3], est.position_W)
        np.testing.assert_array_equal(obs[6:8], est.rpy[:2])
        assert obs[8] == math.sin(est.rpy[2]) and obs[9] == math.cos(est.rpy[2])
        np.testing.assert_array_equal(tobs[0:3], s.position_W)
        np.testing.assert_array_equal(tobs[10:13], s.rpy_rate)
        ref = obs[0:3] - obs[17:20]
        a = np.clip(env.hover_action + 0.01 * np.sin(k + np.arange(4)), -1, 1)
        obs, *_ = env.step(a)
        tobs, *_ = truth_env.step(a)
        np.testing.assert_allclose(env.loop.series["ref_position"][k], ref, atol=1e-12)
    assert not np.array_equal(obs[0:3], tobs[0:3])  # the estimate is not the truth


def test_volts_to_action_round_trip():
    """volts_to_action inverts action_to_volts to the last bit for every voltage in [u_mid / 2, u_max] (the
    grid of u_mid + a u_half is finer than the voltages' there); below it, within half a step of that grid,
    u_half · 2⁻⁵³ ≈ 1.3e-15 V. The ends map to ±1 exactly."""
    env = QuadrotorEnv("point", duration=0.1)
    rng = np.random.default_rng(0)
    mid, half = env._mid, env._half
    for u in rng.uniform(mid / 2, env.u_max, (2000, 4)):
        assert env.action_to_volts(env.volts_to_action(u)) == tuple(u)
    for u in rng.uniform(env.u_min, mid / 2, (2000, 4)):
        back = np.array(env.action_to_volts(env.volts_to_action(u)))
        assert np.all(np.abs(back - u) <= half * 2.0 ** -53)
    np.testing.assert_array_equal(env.volts_to_action([env.u_min, env.u_max, -5.0, 99.0]), [-1, 1, -1, 1])
    assert env.action_to_volts([-1, 1, -3, 3]) == (env.u_min, env.u_max, env.u_min, env.u_max)


def test_the_env_flies_through_the_controller_seam():
    """The environment's scenario is the task's with controller = "qsim.gym:ActionController" (no settings,
    no variants); the loop built it as every controller, cls(params, Ts, settings)."""
    env = QuadrotorEnv("ground", variant="ground effect", duration=0.1)
    sc = env.scenario
    assert sc.controller == "qsim.gym:ActionController" and sc.controller_settings == {} and sc.variants == ()
    assert sc.ground_effect and sc.duration == 0.1
    assert type(env.loop.controller).__name__ == "ActionController"


@pytest.mark.parametrize("kwargs, match", [
    ({"observe": "both"}, "observe"),
    ({"render_mode": "human"}, "render_mode"),
    ({"reward_weights": {"speed": 1.0}}, "reward_weights"),
    ({"variant": "nope"}, "variant"),
    ({"seed": -1}, "seed"),
    ({"scenario": 3}, "scenario"),
])
def test_bad_arguments_are_one_line_errors(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        QuadrotorEnv(**{"scenario": "point", **kwargs})


def test_the_example_flies():
    r = subprocess.run([sys.executable, "examples/gym_hover.py", "--episodes", "2", "--duration", "1"],
                       capture_output=True, text=True, env=_env_root(), cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 2 and all("100 steps" in ln and "duration reached" in ln for ln in lines), r.stdout
