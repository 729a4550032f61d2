"""A delayed env inside a plain Python training loop."""

import numpy as np

import delayrl


def test_tabular_q_learning_on_delayed_frozen_lake_beats_random():
    """Q-learning in numpy on the augmented state (s_{t-1}, a_{t-1}) learns a policy
    whose discounted return is well above the random policy's."""
    d = 1
    env = delayrl.make("frozen-lake", delay=d)
    n_s, n_a, gamma = env.observation_space.n, env.action_space.n, env.gamma

    def key(obs, info):
        k = int(obs)
        for a in info["pending_actions"]:
            k = k * n_a + int(a)
        return k

    def evaluate(policy, episodes=200, seed=1000):
        total = 0.0
        for e in range(episodes):
            obs, info = env.reset(seed=seed + e)
            g, ret = 1.0, 0.0
            while True:
                obs, r, terminated, truncated, info = env.step(policy(obs, info))
                ret += g * r
                g *= gamma
                if terminated or truncated:
                    break
            total += ret
        return total / episodes

    rng = np.random.default_rng(0)
    random_return = evaluate(lambda o, i: int(rng.integers(n_a)))
    q = np.ones((n_s * n_a**d, n_a))  # optimistic: every pair gets tried
    obs, info = env.reset(seed=0)
    s = key(obs, info)
    for _ in range(60_000):
        a = int(rng.integers(n_a)) if rng.random() < 0.1 else int(q[s].argmax())
        obs, r, terminated, truncated, info = env.step(a)
        s2 = key(obs, info)
        q[s, a] += 0.2 * (r + (0.0 if terminated else gamma * q[s2].max()) - q[s, a])
        s = s2
        if terminated or truncated:
            obs, info = env.reset()
            s = key(obs, info)
    learned = evaluate(lambda o, i: int(q[key(o, i)].argmax()))
    assert learned > 10 * max(random_return, 1e-3), (learned, random_return)
