"""A Gymnasium environment on top of :class:`~qsim.closed_loop.ClosedLoop`: ``qsim/Quadrotor-v0``.

``pip install 'qsim-quadrotor[gym]'``, then ``gymnasium.make("qsim/Quadrotor-v0", scenario="point")`` after
``import qsim.gym`` (or ``gymnasium.make("qsim.gym:qsim/Quadrotor-v0", ...)``, which imports it).

The agent takes the controller's place in the loop, through the same seam every controller uses: the
environment flies its scenario with ``controller = "qsim.gym:ActionController"``, a controller class whose
``step(state, ref)`` returns the four voltages the environment set last. Everything else is the scenario's:
plant, sensors, estimator, links, faults, wind, the path tracker and the reference filter (its reference is
what the observation's errors and the reward are measured against).

**Action** (``Box(-1, 1, (4,), float64)``): the four motor voltages scaled to [−1, 1],
u_i = u_mid + a_i u_half with u_mid = (u_min + u_max)/2, u_half = (u_max − u_min)/2 (``params.rotor.u_min``,
``u_max`` of the controller's model; the paper's 0-24 V). Actions outside [−1, 1] are clipped. float64, so a
voltage survives the scaling: :meth:`QuadrotorEnv.volts_to_action` returns an action that scales back to the
exact voltage (to the last bit) wherever one exists.

**Observation** (``Box((24,), float64)``), at the control instant the loop rests at, from the estimate the
controller would fly on (the estimator's output, or the true state on the true-state loop; ``observe="truth"``:
always the true plant state):

====== ============================================ =========
index  quantity                                     unit
====== ============================================ =========
0:3    position ζ in K_E                            m
3:6    velocity ζ̇ in K_E                            m/s
6:8    roll Φ, pitch Θ                              rad
8:10   sin Ψ, cos Ψ (yaw, continuous in the loop)   −
10:13  Euler rates η̇ = (Φ̇, Θ̇, Ψ̇)                  rad/s
13:17  rotor speeds Ω_i (tachometer, else Ω_h)      rad/s
17:20  position error ζ − ξ_d                       m
20:23  velocity error ζ̇ − ξ̇_d                       m/s
23     yaw error Ψ − Ψ_d wrapped to [−π, π)         rad
====== ============================================ =========

ξ_d, ξ̇_d, Ψ_d are the reference filter's outputs at this instant: the reference the next ``step`` flies
against (the ``ref_position`` / ``ref_yaw`` row it writes), no lag. The estimate's rotor speeds are the
tachometer's when the scenario has one; otherwise the hover speed Ω_h (the action controller has no Ω_d).
The episode's last observation (after a crash or at the end of the duration, where the loop takes no further
estimate) is the true state, its non-finite entries set to 0.

**Reward** per control period, at the instant the period ends, on the *true* state (the tracking the mission
is about, whatever the agent observes)::

    r = −( w_position ‖ζ − ξ_d‖² + w_yaw wrap(Ψ − Ψ_d)² + w_action ‖a − a_h‖² / 4 )

with a_h the hover voltage's action; a crash gives ``r = −crash_penalty`` instead. Defaults: w_position = 1
[1/m²], w_yaw = 0.1 [1/rad²], w_action = 0.01, crash_penalty = 100 (``reward_weights={...}`` changes them).

**Episode end**: ``terminated`` when the loop's crash checks end the run (non-finite state, tilt beyond 90°,
ground contact faster than 0.5 m/s, MuJoCo resetting, a non-finite row); ``truncated`` when the duration
(the scenario's, or ``duration=``) is flown. ``info``: ``t`` [s], ``k`` (control sample), ``crash`` (the
reason, or None), ``u_volts`` (the voltages the period flew). Ctrl-C inside a step is raised again.

**Reset**: ``reset(seed=s)`` restarts the loop with seed ``s`` (every random source of the scenario: sensors,
estimator, links, wind): the same seed gives the same observations and, for the same actions, the same
trajectory, bit for bit. ``reset()`` without a seed draws the loop's seed from the environment's generator
(``self.np_random``), so it too is reproducible after a seeded reset; the constructor's ``seed`` is the seed of
the first reset that gives none.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as e:  # pragma: no cover - the optional extra
    raise ImportError("qsim.gym needs gymnasium: pip install 'qsim-quadrotor[gym]'") from e

from qsim.closed_loop import ClosedLoop
from qsim.control import ControlInput
from qsim.kinematics import wrap_angle
from qsim.scenario import Scenario

__all__ = ["QuadrotorEnv", "ActionController", "ENV_ID", "OBSERVATION", "REWARD_WEIGHTS"]

ENV_ID = "qsim/Quadrotor-v0"
ACTION_CONTROLLER = "qsim.gym:ActionController"
# the observation's layout: name -> (start, stop, unit)
OBSERVATION = {"position": (0, 3, "m"), "velocity": (3, 6, "m/s"), "roll_pitch": (6, 8, "rad"),
               "sin_cos_yaw": (8, 10, ""), "rpy_rate": (10, 13, "rad/s"), "rotor_speeds": (13, 17, "rad/s"),
               "position_error": (17, 20, "m"), "velocity_error": (20, 23, "m/s"), "yaw_error": (23, 24, "rad")}
OBS_SIZE = 24
REWARD_WEIGHTS = {"position": 1.0, "yaw": 0.1, "action": 0.01, "crash_penalty": 100.0}


class ActionController:
    """The controller the environment flies: ``step(state, ref)`` returns :attr:`action`, the four voltages [V]
    the environment set for this period (the hover voltage until it sets any). Built as every controller,
    ``cls(params, Ts, settings)``; it takes no settings."""

    def __init__(self, params, Ts: float, settings=None) -> None:
        self.action = (float(params.hover_voltage),) * 4

    def step(self, state, ref):
        return self.action



def _scenario(scenario, variant: str | None, duration: float | None) -> Scenario:
    if isinstance(scenario, (str, Path)):
        from qsim.scenario_lookup import load_scenario

        scenario = load_scenario(str(scenario))
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a scenario name, a path to a scenario script or a qsim.Scenario, "
                        f"got {type(scenario).__name__} {scenario!r:.80}")
    if variant is not None:
        runs = dict(scenario.runs())
        if variant not in runs:
            raise ValueError(f"variant: expected one of {', '.join(runs)}, got {variant!r}")
        scenario = runs[variant]
    over: dict[str, Any] = {"controller": ACTION_CONTROLLER}
    if duration is not None:
        over["duration"] = duration
    return dataclasses.replace(scenario.with_overrides(over, variants=()), controller_settings={})


class QuadrotorEnv(gymnasium.Env):
    """``qsim/Quadrotor-v0``: the closed loop of a scenario with the agent as its controller (see the module
    docstring for the action, observation, reward and episode end).

    ``scenario``: a built-in name (``"point"``), a path to a scenario script or a :class:`~qsim.Scenario` (its
    waypoints are the task); ``variant``: one of its variants' labels (default: the scenario itself);
    ``seed``: the loop's seed for the first reset without one; ``observe``: ``"estimate"`` (what a controller
    sees) or ``"truth"``; ``duration``: the episode length [s] (default: the scenario's);
    ``reward_weights``: some of :data:`REWARD_WEIGHTS` replaced; ``render_mode``: None (no rendering; record a
    run with ``qsim run`` instead).

    Attributes: :attr:`loop` (the :class:`~qsim.ClosedLoop`; ``loop.result()`` is the episode's
    :class:`~qsim.result.Result`, with every series :func:`qsim.simulate` gives), :attr:`scenario` (what the
    loop flies), :attr:`u_min`, :attr:`u_max` [V], :attr:`hover_action` (the action of the hover voltage u_h,
    four equal values)."""

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Path | Scenario = "point", seed: int | None = None, observe: str = "estimate",
                 duration: float | None = None, render_mode: str | None = None, *, variant: str | None = None,
                 reward_weights: Mapping[str, float] | None = None) -> None:
        if observe not in ("estimate", "truth"):
            raise ValueError(f"observe: expected 'estimate' or 'truth', got {observe!r}")
        if render_mode is not None:
            raise ValueError(f"render_mode: expected None (qsim.gym does not render), got {render_mode!r}")
        weights = dict(REWARD_WEIGHTS)
        for key, value in dict(reward_weights or {}).items():
            if key not in weights:
                raise ValueError(f"reward_weights: unknown key {key!r}, expected one of {', '.join(weights)}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"reward_weights.{key}: expected a finite number, got {value!r}")
            weights[key] = float(value)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed: expected a non-negative integer or None, got {seed!r}")
        self.render_mode = None
        self.observe = observe
        self.reward_weights = weights
        self.scenario = sc = _scenario(scenario, variant, duration)
        p = sc.controller_params()
        self.u_min, self.u_max = float(p.rotor.u_min), float(p.rotor.u_max)
        self._mid, self._half = 0.5 * (self.u_min + self.u_max), 0.5 * (self.u_max - self.u_min)
        self.hover_action = self.volts_to_action((p.hover_voltage,) * 4)
        self._first_seed = None if seed is None else int(seed)
        self.loop = ClosedLoop(sc, 0 if seed is None else int(seed))
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float64)
        inf = np.inf
        low = np.full(OBS_SIZE, -inf)
        high = np.full(OBS_SIZE, inf)
        low[8:10], high[8:10] = -1.0, 1.0
        low[23], high[23] = -math.pi, math.pi
        self.observation_space = spaces.Box(low, high, (OBS_SIZE,), np.float64)
        self._u = (float(p.hover_voltage),) * 4

    # ------------------------------------------------------------------------------------------------ scaling
    def action_to_volts(self, action) -> tuple[float, float, float, float]:
        """The four voltages [V] of ``action`` (clipped to [−1, 1]): u = u_mid + a u_half."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
        mid, half = self._mid, self._half
        return tuple(mid + float(v) * half for v in a)

    def volts_to_action(self, volts) -> np.ndarray:
        """The action of ``volts`` (clipped to [u_min, u_max]): the float64 a in [−1, 1] whose
        :meth:`action_to_volts` is each voltage exactly where such an a exists (it is found from
        (u − u_mid)/u_half by moving a few ulps), else the nearest."""
        mid, half = self._mid, self._half
        out = np.empty(4)
        for i, u in enumerate(np.asarray(volts, dtype=np.float64).reshape(4)):
            u = min(self.u_max, max(self.u_min, float(u)))
            a = min(1.0, max(-1.0, (u - mid) / half))
            best = a
            for _ in range(64):
                v = mid + a * half
                if v == u:
                    best = a
                    break
                if abs(v - u) < abs(mid + best * half - u):
                    best = a
                nxt = float(np.nextafter(a, math.inf if v < u else -math.inf))
                if not -1.0 <= nxt <= 1.0:
                    break
                a = nxt
            out[i] = best
        return out

    # ------------------------------------------------------------------------------------------------ the env
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            loop_seed = int(seed)
        elif self._first_seed is not None:
            loop_seed = self._first_seed
        else:
            loop_seed = int(self.np_random.integers(0, 2**31 - 1))
        self._first_seed = None
        self.loop.reset(loop_seed)
        self._u = tuple(self.loop.controller.action)
        return self._observation(), self._info()

    def step(self, action):
        loop = self.loop
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
        if loop.done:  # stepped past the end (without reset): nothing more flies
            return self._observation(), 0.0, self._terminated(), not self._terminated(), self._info()
        self._u = loop.controller.action = self.action_to_volts(a)
        loop.step()
        crash = loop.crash
        if crash is not None and crash[1] == "interrupted":
            raise KeyboardInterrupt
        terminated = crash is not None
        truncated = loop.done and not terminated
        obs = self._observation()
        if terminated:
            reward = -self.reward_weights["crash_penalty"]
        else:
            reward = self._reward(a)
        return obs, reward, terminated, truncated, self._info()

    def render(self):
        return None

    def close(self) -> None:
        self.loop.close()

    # ------------------------------------------------------------------------------------------------ parts
    def _terminated(self) -> bool:
        return self.loop.crash is not None

    def _info(self) -> dict:
        crash = self.loop.crash
        return {"t": self.loop.t, "k": self.loop.k, "crash": None if crash is None else crash[1],
                "u_volts": np.array(self._u)}

    def _reference(self):
        (x, y, z, yaw), (vx, vy, vz, _), _ = self.loop.reference.outputs()
        return (x, y, z), (vx, vy, vz), yaw

    def _observation(self) -> np.ndarray:
        loop = self.loop
        x = loop.estimate if self.observe == "estimate" and not loop.done else None
        if x is None:  # the truth (asked for, or at the end of the run)
            x = ControlInput.from_plant_state(loop.state)
        pos, vel, (phi, th, psi) = x.position_W, x.velocity_W, x.rpy
        rp, rv, ryaw = self._reference()
        obs = np.array([*pos, *vel, phi, th, math.sin(psi), math.cos(psi), *x.rpy_rate, *x.rotor_speeds,
                        pos[0] - rp[0], pos[1] - rp[1], pos[2] - rp[2], vel[0] - rv[0], vel[1] - rv[1],
                        vel[2] - rv[2], wrap_angle(psi - ryaw)], dtype=np.float64)
        if not np.all(np.isfinite(obs)):
            obs[~np.isfinite(obs)] = 0.0
        return obs

    def _reward(self, a: np.ndarray) -> float:
        s, w = self.loop.state, self.reward_weights
        rp, _, ryaw = self._reference()
        e = s.position_W - np.array(rp)
        du = a - self.hover_action
        return -float(w["position"] * float(e @ e) + w["yaw"] * wrap_angle(float(s.rpy[2]) - ryaw) ** 2
                      + w["action"] * float(du @ du) / 4.0)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="qsim.gym:QuadrotorEnv")
