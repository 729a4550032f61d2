"""Bad arguments raise ValueError/TypeError with the command line's one-line message."""

import subprocess

import numpy as np
import pytest

import delayrl
import delayrl.vector


def cli_error(cli, *args):
    out = subprocess.run([cli, *args], capture_output=True, text=True)
    assert out.returncode == 2, out
    (line,) = [l for l in out.stderr.splitlines() if l.strip()]
    return line


def test_unknown_env_and_bad_parameter_match_the_cli(cli):
    with pytest.raises(ValueError) as e:
        delayrl.make("nope", delay=3)
    assert "error: " + str(e.value) == cli_error(cli, "rollout", "--env", "nope", "--delay", "3")
    with pytest.raises(ValueError) as e:
        delayrl.make("cartpole", r=-1.0)
    assert "error: " + str(e.value) == cli_error(cli, "rollout", "--env", "cartpole", "--r", "-1")


def test_bad_delays_name_the_argument_and_the_cli_reason(cli):
    with pytest.raises(ValueError) as e:
        delayrl.make("cartpole", delay="uniform:7:3")
    reason = cli_error(cli, "rollout", "--env", "cartpole", "--delay", "uniform:7:3").split(": ")[-1]
    assert str(e.value) == "delay: uniform:7:3 has its bounds reversed" and str(e.value).endswith(reason)
    with pytest.raises(ValueError, match="delay: -2 is negative"):
        delayrl.make("cartpole", delay=-2)
    with pytest.raises(TypeError, match="delay: expected an int or a delay string"):
        delayrl.make("cartpole", delay=2.5)
    with pytest.raises(ValueError, match="above the limit"):
        delayrl.make("cartpole", delay=10**6)
    with pytest.raises(ValueError, match="timestamps"):
        delayrl.make("cartpole", delay="uniform:1:3", timestamps="sometimes")


def test_bad_actions_and_calls_out_of_order():
    env = delayrl.make("frozen-lake", delay=2)
    with pytest.raises(RuntimeError, match="call reset before step"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action 4 is out of range: frozen-lake has 4 actions \(0..=3\)"):
        env.step(4)
    with pytest.raises(ValueError, match="out of range"):
        env.step(-1)
    with pytest.raises(TypeError, match="expected an int"):
        env.step("left")
    with pytest.raises(TypeError, match="expected an int"):
        env.step(1.5)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-3)
    with pytest.raises(ValueError, match="queue fill action 9"):
        delayrl.make("frozen-lake", delay=2, fill=9)
    # An environment has no q* to fill greedily from; training does.
    with pytest.raises(ValueError, match="'greedy' needs an undelayed q\\*"):
        delayrl.make("cartpole", delay=2, fill="greedy")
    with pytest.raises(ValueError, match="observation: 'raw' is not a mode"):
        delayrl.make("frozen-lake", observation="raw")
    with pytest.raises(ValueError, match="max_episode_steps"):
        delayrl.make("frozen-lake", max_episode_steps=0)


def test_references_refuse_continuous_tasks_and_bad_states():
    with pytest.raises(ValueError, match="cartpole has no transition table"):
        delayrl.references.q_star("cartpole")
    with pytest.raises(ValueError, match="not a state"):
        delayrl.references.exact_belief("frozen-lake", 99, [0])
    with pytest.raises(ValueError, match="max_amdp_states|augmented states"):
        delayrl.references.OptimalAmdp("frozen-lake", 12, max_states=1000)
    with pytest.raises(ValueError, match="do not fit the constant delay"):
        delayrl.references.OptimalAmdp("stormy-road", 2).act(3, [0])


def test_agents_refuse_bad_configs_and_missing_runs(tmp_path):
    with pytest.raises(ValueError, match="unknown field `stepz`"):
        delayrl.train({"env": "frozen-lake", "stepz": 10})
    with pytest.raises(ValueError, match="smbs.m"):
        delayrl.train({"env": "frozen-lake", "smbs": {"m": 0}})
    with pytest.raises(TypeError, match="config: expected a dict or a TOML path"):
        delayrl.train(42)
    with pytest.raises(ValueError, match="summary.json"):
        delayrl.load(tmp_path / "nothing-here")
    with pytest.raises(ValueError, match="missing.toml: No such file"):
        delayrl.train(str(tmp_path / "missing.toml"))


def test_a_rust_panic_is_a_runtime_error_not_a_crash():
    with pytest.raises(RuntimeError, match="delayrl internal error .*a deliberate panic"):
        delayrl._core._panic_for_tests()


def test_a_callback_into_the_env_it_serves_is_an_error_not_a_deadlock():
    import gymnasium as gym

    from delayrl.wrappers import Delayed

    class Reentrant(gym.Env):
        observation_space = gym.spaces.Discrete(2)
        action_space = gym.spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            return 0, {}

        def step(self, action):
            outer.step(0)  # steps the wrapper that is stepping us
            return 0, 0.0, False, False, {}

    outer = Delayed(Reentrant(), obs_delay=1)
    outer.reset(seed=0)
    with pytest.raises(RuntimeError, match="in use by another call"):
        outer.step(0)
