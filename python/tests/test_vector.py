"""delayrl.vector: many delayed tasks stepped in Rust threads."""

import numpy as np
import pytest

import delayrl
import delayrl.vector


def run(env, seed, steps):
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=seed)
    trace = [obs.copy(), info["pending_actions"].copy()]
    for _ in range(steps):
        actions = rng.integers(0, env.single_action_space.n, size=env.num_envs)
        obs, reward, terminated, truncated, info = env.step(actions)
        trace += [actions, obs.copy(), reward.copy(), terminated.copy(), truncated.copy(), info["pending_actions"].copy()]
    return trace


@pytest.mark.parametrize("name,delay", [("cartpole", 3), ("frozen-lake", 2), ("stormy-road", "uniform:1:4")])
def test_results_do_not_depend_on_the_thread_count(name, delay):
    traces = [run(delayrl.vector.make(name, 7, delay=delay, threads=t), 3, 300) for t in (1, 2, 3, 7)]
    for other in traces[1:]:
        assert len(other) == len(traces[0])
        for a, b in zip(traces[0], other):
            np.testing.assert_array_equal(a, b)


def test_each_sub_env_is_the_single_env_seeded_with_seed_plus_i_and_autoresets_next_step():
    n, seed, d = 4, 10, 2
    venv = delayrl.vector.make("cartpole", n, delay=d, threads=2)
    singles = [delayrl.make("cartpole", delay=d) for _ in range(n)]
    obs, _ = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(obs[i], env.reset(seed=seed + i)[0])
    ended = [False] * n
    rng = np.random.default_rng(1)
    resets = 0
    for _ in range(400):
        actions = rng.integers(0, 2, size=n)
        obs, reward, terminated, truncated, _ = venv.step(actions)
        for i, env in enumerate(singles):
            if ended[i]:
                # NEXT_STEP autoreset: this step reset the sub-env and ignored its action.
                expect, _ = env.reset()
                np.testing.assert_array_equal(obs[i], expect)
                assert reward[i] == 0 and not terminated[i] and not truncated[i]
                ended[i] = False
                resets += 1
                continue
            o, r, te, tr, _ = env.step(int(actions[i]))
            np.testing.assert_array_equal(obs[i], o)
            assert (reward[i], terminated[i], truncated[i]) == (r, te, tr)
            ended[i] = te or tr
    assert resets > 0


def test_spaces_are_batched():
    venv = delayrl.vector.make("frozen-lake", 5, delay=3)
    assert venv.observation_space.shape == (5,) and venv.action_space.shape == (5,)
    obs, info = venv.reset(seed=0)
    assert obs.dtype == np.int64 and info["pending_actions"].shape == (5, 3)
    box = delayrl.vector.make("cartpole", 3)
    assert box.observation_space.shape == (3, 4) and box.reset(seed=0)[0].dtype == np.float32


def test_bad_actions_and_sizes_are_value_errors():
    venv = delayrl.vector.make("cartpole", 2, delay=1)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions\[1\] = 2 is out of range"):
        venv.step([0, 2])
    with pytest.raises(ValueError, match="3 given for 2 sub-environments"):
        venv.step([0, 1, 0])
    with pytest.raises(ValueError, match="num_envs"):
        delayrl.vector.make("cartpole", 0)
