"""delayrl.make: Gymnasium's checker on every task, and the info contract."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import delayrl

DELAYS = [0, 1, 5, "uniform:3:7", "markov:2:0.3"]


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("name", delayrl.env_names())
@pytest.mark.parametrize("delay", DELAYS)
def test_check_env_on_every_task_and_delay(name, delay):
    check_env(delayrl.make(name, delay=delay), skip_render_check=True)


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("name", delayrl.env_names())
def test_check_env_augmented_observation(name):
    env = delayrl.make(name, delay=3, observation="augmented")
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=4)
    n = env.action_space.n
    blocks = obs[-3 * n:].reshape(3, n)
    # One one-hot block per pending action, oldest first.
    assert (blocks.argmax(axis=1) == info["pending_actions"]).all()
    assert (blocks.sum(axis=1) == 1).all()


def test_every_task_is_listed():
    assert delayrl.env_names() == ["stormy-road", "frozen-lake", "cartpole", "puddle-world", "cliff"]


def test_info_carries_the_augmented_state_and_the_revealed_transition():
    env = delayrl.make("frozen-lake", delay=4)
    obs, info = env.reset(seed=3)
    assert info["delayed_obs"] == obs and info["age"] == 4 and len(info["pending_actions"]) == 4
    assert info["transitions"] == []
    sent = list(info["pending_actions"])
    for t in range(30):
        a = t % 4
        obs, reward, terminated, truncated, info = env.step(a)
        sent.append(a)
        (tr,) = info["transitions"]
        # What arrives is the transition of the action sent d steps ago, and the agent's
        # pending actions are exactly the d it sent since.
        assert tr["action"] == sent[t]
        assert list(info["pending_actions"]) == sent[t + 1 : t + 5]
        assert tr["next_state"] == obs and tr["reward"] == reward
        if terminated or truncated:
            break


def test_the_undelayed_env_is_the_zero_delay_case_and_observations_shift_by_d():
    d, seed = 3, 11
    bare = delayrl.make("cartpole", delay=0)
    late = delayrl.make("cartpole", delay=d)
    _, info = late.reset(seed=seed)
    actions = list(info["pending_actions"]) + [1, 0, 1, 1, 0, 0, 1, 0]
    obs0, _ = bare.reset(seed=seed)
    undelayed = [obs0] + [bare.step(a)[0] for a in actions]
    for k, a in enumerate(actions[d:]):
        obs, *_ = late.step(a)
        np.testing.assert_array_equal(obs, undelayed[k + 1])


def test_random_delays_keep_observations_in_order_and_ages_in_range():
    env = delayrl.make("stormy-road", delay="uniform:2:6")
    _, info = env.reset(seed=0)
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(0)
        # In-order delivery holds the newest arrival, whose age stays within the bounds.
        assert 2 <= info["age"] <= 6
        assert len(info["pending_actions"]) == info["age"]
        if terminated or truncated:
            env.reset()
    hidden = delayrl.make("stormy-road", delay="uniform:2:6", timestamps="hidden")
    _, info = hidden.reset(seed=0)
    assert info["age"] is None


def test_seeds_reproduce_and_unseeded_resets_continue():
    env = delayrl.make("cartpole", delay=2)
    a = [env.reset(seed=9)[0]] + [env.step(1)[0] for _ in range(5)]
    b = [env.reset(seed=9)[0]] + [env.step(1)[0] for _ in range(5)]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    first, _ = env.reset()
    second, _ = env.reset()
    assert not np.array_equal(first, second)


def test_max_episode_steps_truncates():
    env = delayrl.make("cartpole", delay=2, max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(1)[3] for _ in range(5)]
    # The limit counts undelayed steps; each agent step reveals one of them.
    assert flags == [False, False, False, False, True]


def test_render_ansi_draws_the_true_grid():
    env = delayrl.make("frozen-lake", delay=1, render_mode="ansi")
    env.reset(seed=0)
    picture = env.render()
    assert isinstance(picture, str) and "G" in picture


@pytest.mark.skipif(not delayrl._core.ATARI, reason="the wheel was built without Atari (bash scripts/setup-ale.sh)")
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_an_atari_game_is_a_checked_gymnasium_env_with_image_observations():
    env = delayrl.make("atari-freeway", delay=2)
    assert env.observation_space.shape == (4, 84, 84) and env.observation_space.dtype == np.uint8
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    obs2, *_ = env.step(1)
    assert obs2.dtype == np.uint8 and len(info["pending_actions"]) == 2


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_tasks_are_registered_with_gymnasium():
    import gymnasium as gym

    env = gym.make("delayrl/frozen-lake-v0", delay=3, render_mode="ansi")
    check_env(env.unwrapped)
    obs, info = env.reset(seed=2)
    assert len(info["pending_actions"]) == 3
    bare = delayrl.make("frozen-lake", delay=3)
    assert bare.reset(seed=2)[0] == obs
    assert [e for e in gym.registry if e.startswith("delayrl/")] == [f"delayrl/{n}-v0" for n in delayrl.env_names()]
