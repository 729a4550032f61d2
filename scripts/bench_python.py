"""delayrl from Python against Gymnasium, measured in the same run (one thread unless said).

    python scripts/bench_python.py [STEPS]

1. One delayed CartPole driven from Python: ``delayrl.make("cartpole", delay=5)`` against
   ``gymnasium.make("CartPole-v1")`` in Gymnasium's ``DelayObservation(delay=5)``. (That
   wrapper delays only the observation, so it does less than ours: reward and termination
   arrive undelayed.)
2. 16 of them as a vector env: ``delayrl.vector.make`` (Rust threads) against
   ``gymnasium.vector.SyncVectorEnv`` of the same wrapped CartPoles.

Each figure is the median of 3 repeats of STEPS agent steps (per sub-env for the vector
envs) under random actions drawn beforehand.
"""

import statistics
import sys
import time

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import DelayObservation

import delayrl
import delayrl.vector

STEPS = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
DELAY, N_ENVS, REPEATS = 5, 16, 3


def single(env, actions):
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def vector(env, actions):
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return actions.size / (time.perf_counter() - start)


def median(f, *args):
    return statistics.median(f(*args) for _ in range(REPEATS))


rng = np.random.default_rng(0)
acts = [int(a) for a in rng.integers(0, 2, size=STEPS)]
ours = median(single, delayrl.make("cartpole", delay=DELAY), acts)
theirs = median(single, DelayObservation(gym.make("CartPole-v1"), delay=DELAY), acts)
print(f"python single env, cartpole delay {DELAY}: delayrl {ours:,.0f} steps/s, Gymnasium+DelayObservation {theirs:,.0f} steps/s -> {ours / theirs:.1f}x")

vsteps = max(STEPS // N_ENVS, 1000)
vacts = rng.integers(0, 2, size=(vsteps, N_ENVS))
peer = median(
    vector,
    gym.vector.SyncVectorEnv([lambda: DelayObservation(gym.make("CartPole-v1"), delay=DELAY) for _ in range(N_ENVS)]),
    vacts,
)
for threads in (1, 2):
    mine = median(vector, delayrl.vector.make("cartpole", N_ENVS, delay=DELAY, threads=threads), vacts)
    print(
        f"python vector env, {N_ENVS} x cartpole delay {DELAY}, {threads} thread(s): delayrl {mine:,.0f} env steps/s, "
        f"SyncVectorEnv {peer:,.0f} env steps/s -> {mine / peer:.1f}x"
    )
