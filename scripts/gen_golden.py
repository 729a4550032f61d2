"""Writes the Gymnasium golden files that delayrl's parity tests read.

Run through scripts/gen-golden.sh, which installs gymnasium==1.4.0 into its own
virtualenv. The Rust tests only read the committed JSON, so they need no Python.
"""
import json
import sys

import gymnasium as gym
import numpy as np

out = sys.argv[1]

# CartPole-v1: initial state, actions, and what Gymnasium returns at every step.
episodes = []
for ep in range(30):
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=1000 + ep)
    init = [float(x) for x in env.unwrapped.state]
    rng = np.random.default_rng(ep)
    # Episodes 0..24 use random actions; 25..29 a balancing controller, so the
    # 500-step truncation is exercised too.
    balance = ep >= 25
    steps = []
    while True:
        s = env.unwrapped.state
        a = int(s[2] + 0.5 * s[3] > 0) if balance else int(rng.integers(2))
        obs, reward, terminated, truncated, _ = env.step(a)
        steps.append({
            "action": a,
            "obs": [float(x) for x in obs],
            "state": [float(x) for x in env.unwrapped.state],
            "reward": float(reward),
            "terminated": bool(terminated),
            "truncated": bool(truncated),
        })
        if terminated or truncated:
            break
    episodes.append({"seed": 1000 + ep, "initial_state": init, "steps": steps})
with open(f"{out}/cartpole_v1.json", "w") as f:
    json.dump({"gymnasium": gym.__version__, "episodes": episodes}, f)

# FrozenLake-v1 8x8: the full table env.unwrapped.P for each r, success_rate = 1 - 2r.
tables = []
for r in [0.0, 0.05, 0.1, 0.15, 0.25]:
    if r == 0.0:
        env = gym.make("FrozenLake-v1", map_name="8x8", is_slippery=False)
    else:
        env = gym.make("FrozenLake-v1", map_name="8x8", is_slippery=True, success_rate=1.0 - 2.0 * r)
    P = env.unwrapped.P
    rows = [[[[float(p), int(s2), float(rew), bool(term)] for (p, s2, rew, term) in P[s][a]]
             for a in range(4)] for s in range(64)]
    tables.append({"r": r, "P": rows})
with open(f"{out}/frozenlake8x8_P.json", "w") as f:
    json.dump({"gymnasium": gym.__version__, "tables": tables}, f)
print("wrote", out)
