"""Fly qsim's point task from Gymnasium: ``python examples/gym_hover.py [--episodes 3] [--duration 5]``.

The policy is a hand-written proportional-derivative law on the observation (no learning): the collective
voltage from the height and vertical-velocity errors around the hover action, roll and pitch differential
voltages from the tilt, its rate and the horizontal errors. It holds the vehicle near the reference while the
reference filter moves it towards the waypoint (point, 5 s: 56 mm maximum position error; the paper's
backstepping law: 4 mm). ``--random`` flies uniform random actions instead: their mean, 12 V, is below the
hover voltage, so the vehicle falls (the point task's model has no floor; on ``model = "scene"`` it would end
``terminated`` by ground contact). Needs ``pip install 'qsim-quadrotor[gym]'``.
"""

from __future__ import annotations

import argparse

import gymnasium
import numpy as np

import qsim.gym  # noqa: F401  (registers qsim/Quadrotor-v0)


def pd_policy(obs: np.ndarray, a_hover: float) -> np.ndarray:
    """Four actions in [−1, 1] from the observation (layout: qsim.gym.OBSERVATION)."""
    ex, ey, ez = obs[17:20]  # position error ζ − ξ_d [m]
    evx, evy, evz = obs[20:23]  # velocity error [m/s]
    roll, pitch = obs[6:8]
    droll, dpitch = obs[10:12]
    s, c = obs[8], obs[9]
    # horizontal errors in the yaw frame; the tilt that pushes back against them (small angles)
    fx, fy = c * ex + s * ey, -s * ex + c * ey
    fvx, fvy = c * evx + s * evy, -s * evx + c * evy
    pitch_d = -(0.3 * fx + 0.3 * fvx)
    roll_d = 0.3 * fy + 0.3 * fvy
    collective = a_hover - 0.15 * ez - 0.15 * evz
    t_roll = 0.3 * (roll_d - roll) - 0.05 * droll
    t_pitch = 0.3 * (pitch_d - pitch) - 0.05 * dpitch
    t_yaw = 0.1 * obs[23] + 0.05 * obs[12]  # rotors 1 and 3 faster: the yaw rate goes negative
    # rotor 3 faster than 1 pitches up (+Θ), rotor 4 faster than 2 rolls right (+Φ)
    a = np.array([collective - t_pitch + t_yaw, collective - t_roll - t_yaw, collective + t_pitch + t_yaw,
                  collective + t_roll - t_yaw])
    return np.clip(a, -1.0, 1.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="point")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0, help="episode length [s]")
    ap.add_argument("--random", action="store_true", help="uniform random actions instead of the PD policy")
    args = ap.parse_args(argv)
    env = gymnasium.make("qsim/Quadrotor-v0", scenario=args.scenario, duration=args.duration)
    a_hover = float(env.unwrapped.hover_action[0])  # the action of the hover voltage
    env.action_space.seed(0)
    for episode in range(args.episodes):
        obs, info = env.reset(seed=episode)
        ret, steps, worst = 0.0, 0, 0.0
        while True:
            action = env.action_space.sample() if args.random else pd_policy(obs, a_hover)
            obs, reward, terminated, truncated, info = env.step(action)
            ret += reward
            steps += 1
            worst = max(worst, float(np.linalg.norm(obs[17:20])))
            if terminated or truncated:
                break
        end = f"crash: {info['crash']}" if terminated else "duration reached"
        print(f"episode {episode}: {steps} steps, t = {info['t']:.2f} s, return {ret:.3f}, "
              f"max position error {1e3 * worst:.1f} mm, {end}")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
