"""Stable-Baselines3's DQN on CartPole whose feedback arrives 3 steps late.

    pip install ./python stable-baselines3      # torch comes with SB3
    python python/examples/sb3_dqn_delayed_cartpole.py [STEPS]

Two agents learn from the same delayed task: one sees only the delayed state s_{t-3}
(what Gymnasium's DelayObservation gives), the other the augmented state, s_{t-3} with
one-hot blocks of the three actions still in flight (``observation="augmented"``). The
augmented agent has what it needs to act well; the delayed-only one has to guess.
"""

import sys

import numpy as np
from stable_baselines3 import DQN

import delayrl

STEPS = int(sys.argv[1]) if len(sys.argv) > 1 else 50_000
DELAY = 3


def evaluate(model, env, episodes=20, seed=10_000):
    returns = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(int(action))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


for observation in ("delayed", "augmented"):
    env = delayrl.make("cartpole", delay=DELAY, observation=observation)
    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        buffer_size=50_000,
        learning_starts=1_000,
        train_freq=1,
        target_update_interval=500,
        exploration_fraction=0.2,
        exploration_final_eps=0.02,
        policy_kwargs={"net_arch": [64, 64]},
        seed=0,
        verbose=0,
    )
    model.learn(total_timesteps=STEPS)
    print(f"DQN on cartpole, delay {DELAY}, observation={observation}: mean return {evaluate(model, env):.1f}")
