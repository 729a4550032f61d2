"""delayrl.wrappers.Delayed around any Gymnasium environment."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import delayrl
from delayrl.wrappers import Delayed


def stream(env, seed, actions, episodes=3):
    """Everything the agent sees over a few episodes under a fixed action sequence."""
    out = []
    obs, info = env.reset(seed=seed)
    out.append(("reset", np.asarray(obs).tolist(), list(map(int, info["pending_actions"])), info["age"]))
    k, ep = 0, 0
    while ep < episodes:
        obs, reward, terminated, truncated, info = env.step(actions[k % len(actions)])
        k += 1
        out.append(
            (np.asarray(obs).tolist(), reward, terminated, truncated, list(map(int, info["pending_actions"])), info["age"])
        )
        if terminated or truncated:
            ep += 1
            obs, info = env.reset()
            out.append(("reset", np.asarray(obs).tolist(), list(map(int, info["pending_actions"])), info["age"]))
    return out


@pytest.mark.parametrize("name", ["stormy-road", "frozen-lake", "cartpole", "puddle-world"])
@pytest.mark.parametrize(
    "obs_delay,action_delay",
    [(3, 0), (0, 3), (2, 2), ("uniform:1:5", 0), ("markov:2:0.3", 1), (0, "uniform:0:2")],
)
def test_wrapping_a_delayrl_task_from_python_gives_the_rust_wrappers_stream(name, obs_delay, action_delay):
    actions = [0, 1, 1, 0, 1, 0, 0, 1, 1, 1, 0]
    rust = delayrl.make(name, delay=obs_delay, action_delay=action_delay)
    python = Delayed(delayrl.make(name, delay=0), obs_delay=obs_delay, action_delay=action_delay)
    assert stream(python, 5, actions) == stream(rust, 5, actions)


def test_a_discrete_gymnasium_env_passes_check_env_and_sees_its_states_d_steps_late():
    d, seed = 4, 7
    env = Delayed(gym.make("CartPole-v1"), obs_delay=d)
    with pytest.warns(UserWarning):
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=seed)
    bare = gym.make("CartPole-v1")
    first, _ = bare.reset(seed=seed)
    np.testing.assert_array_equal(obs, first)
    actions = list(info["pending_actions"]) + [1, 0, 0, 1, 1, 0, 1]
    # The fill actions reached the env first, so the undelayed stream runs them first.
    undelayed = [bare.step(a)[0] for a in actions]
    for k, a in enumerate(actions[d:]):
        obs, _, _, _, info = env.step(a)
        np.testing.assert_array_equal(obs, undelayed[k])
        (tr,) = info["transitions"]
        assert tr["action"] == actions[k] and isinstance(tr["info"], dict)


def test_a_box_action_space_is_filled_by_the_seeded_sampler_and_delays_actions():
    d, seed = 3, 2
    env = Delayed(gym.make("Pendulum-v1"), action_delay=d)
    with pytest.warns(UserWarning):
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=seed)
    fill = info["pending_actions"]
    assert len(fill) == d and all(env.action_space.contains(a) for a in fill)
    # The same seed draws the same fill; another seed draws another.
    _, again = env.reset(seed=seed)
    assert all(np.array_equal(a, b) for a, b in zip(fill, again["pending_actions"]))
    _, other = env.reset(seed=seed + 1)
    assert not all(np.array_equal(a, b) for a, b in zip(fill, other["pending_actions"]))
    env.reset(seed=seed)
    bare = gym.make("Pendulum-v1")
    bare.reset(seed=seed)
    sent = [np.array([0.5], dtype=np.float32) * k for k in range(-4, 5)]
    applied = list(fill) + sent
    for k, a in enumerate(sent):
        obs, reward, *_ = env.step(a)
        expect, expect_reward, *_ = bare.step(applied[k])
        np.testing.assert_array_equal(obs, expect)
        assert reward == expect_reward


def test_a_given_fill_action_is_used():
    zero = np.zeros(1, dtype=np.float32)
    env = Delayed(gym.make("Pendulum-v1"), obs_delay=2, fill=zero)
    _, info = env.reset(seed=0)
    assert all(np.array_equal(a, zero) for a in info["pending_actions"])
    with pytest.raises(ValueError, match="fill"):
        Delayed(gym.make("Pendulum-v1"), obs_delay=2, fill=np.array([9.0], dtype=np.float32))
    cart = Delayed(gym.make("CartPole-v1"), obs_delay=3, fill=1)
    _, info = cart.reset(seed=0)
    assert list(info["pending_actions"]) == [1, 1, 1]


class Counter(gym.Env):
    """A MultiDiscrete-action env written in Python: the state counts the steps and
    remembers the last action, so the delay is visible in the observation."""

    observation_space = gym.spaces.Box(0, 1000, shape=(3,), dtype=np.float32)
    action_space = gym.spaces.MultiDiscrete([3, 5])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(3, dtype=np.float32), {"t": 0}

    def step(self, action):
        self.t += 1
        obs = np.array([self.t, action[0], action[1]], dtype=np.float32)
        return obs, float(self.t), self.t >= 12, False, {"t": self.t}


def test_a_multidiscrete_python_env_sees_each_action_d_steps_later():
    d = 3
    env = Delayed(Counter(), obs_delay=1, action_delay=2)
    obs, info = env.reset(seed=1)
    sent = list(info["pending_actions"])
    k = 0
    while True:
        a = np.array([k % 3, k % 5])
        obs, reward, terminated, _, info = env.step(a)
        sent.append(a)
        # The observation holds the step count and the action applied at that step:
        # the one sent d steps before.
        t = int(obs[0])
        np.testing.assert_array_equal(obs[1:], sent[t - 1])
        assert info["transitions"][0]["info"] == {"t": t} and reward == t
        k += 1
        if terminated:
            break
    # One undelayed transition is revealed per agent step, so the end comes at step 12.
    assert t == 12 and k == 12 and len(sent) == 12 + d


def test_errors_from_the_wrapped_env_surface_as_themselves():
    class Broken(Counter):
        def step(self, action):
            raise KeyError("the plant is down")

    env = Delayed(Broken(), obs_delay=0, action_delay=1)
    env.reset(seed=0)
    with pytest.raises(KeyError, match="plant is down"):
        env.step(np.array([0, 0]))
    cart = Delayed(gym.make("CartPole-v1"), obs_delay=1)
    cart.reset(seed=0)
    with pytest.raises(ValueError, match=r"action 5 is out of range: the action space is Discrete\(2, start=0\)"):
        cart.step(5)


def test_reset_options_reach_the_wrapped_env():
    class Remember(Counter):
        def reset(self, *, seed=None, options=None):
            self.options = options
            return super().reset(seed=seed)

    inner = Remember()
    env = Delayed(inner, obs_delay=2)
    env.reset(seed=0, options={"start": 3})
    assert inner.options == {"start": 3}
    env.reset(seed=0)
    assert inner.options is None
