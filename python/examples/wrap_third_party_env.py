"""The delay wrapper around any Gymnasium environment: Pendulum (a Box action space)
with its actions 2 steps late on their way in and its observations 3 steps late on their
way out.

    pip install ./python
    python python/examples/wrap_third_party_env.py

A PD controller that ignores the delay acts on a state 5 steps old; one that predicts
forward through the pending actions with a model of the pendulum acts on an estimate of
the present. The second swings less.
"""

import gymnasium as gym
import numpy as np

from delayrl.wrappers import Delayed

G, M, L, DT, MAX_SPEED = 10.0, 1.0, 1.0, 0.05, 8.0


def predict(obs, pending):
    """Rolls Pendulum's own equations through the pending actions (the true model)."""
    cos, sin, speed = obs
    theta = np.arctan2(sin, cos)
    for a in pending:
        u = float(np.clip(a[0], -2.0, 2.0))
        speed = np.clip(speed + (3 * G / (2 * L) * np.sin(theta) + 3.0 / (M * L**2) * u) * DT, -MAX_SPEED, MAX_SPEED)
        theta = theta + speed * DT
    return theta, speed


def controller(theta, speed):
    angle = ((theta + np.pi) % (2 * np.pi)) - np.pi
    return np.array([np.clip(-10.0 * angle - 2.0 * speed, -2.0, 2.0)], dtype=np.float32)


def run(plan, episodes=5):
    env = Delayed(gym.make("Pendulum-v1", g=G), obs_delay=3, action_delay=2)
    total = 0.0
    for e in range(episodes):
        obs, info = env.reset(seed=e)
        done = False
        while not done:
            if plan:
                theta, speed = predict(obs, info["pending_actions"])
            else:
                theta, speed = np.arctan2(obs[1], obs[0]), obs[2]
            obs, reward, terminated, truncated, info = env.step(controller(theta, speed))
            total += reward
            done = terminated or truncated
    return total / episodes


if __name__ == "__main__":
    naive, planned = run(plan=False), run(plan=True)
    print(f"Pendulum, 5 steps of delay: PD on the stale state {naive:.1f}, PD on the predicted state {planned:.1f}")
