"""delayrl's tasks as Gymnasium environments behind the delay wrapper."""

from typing import Any, Optional, Union

import gymnasium as gym
import numpy as np

from . import _core
from ._spaces import augmented_box, check_seed, to_gym

Delay = Union[int, str]


def env_names():
    """The classic tasks' names, in the paper's order."""
    return list(_core.env_names())


class DelayedEnv(gym.Env):
    """One of delayrl's tasks, whose feedback arrives ``delay`` steps late.

    ``step(a_t)`` returns ``s_{t-d+1}`` (or, with ``observation="augmented"``, that state
    with one-hot blocks of the pending actions), the reward ``r_{t-d}`` and the flags of
    that state, exactly as the Rust wrapper does. ``info`` carries the agent's
    information ``I_t``: ``delayed_obs`` (``s_{t-d}``), ``pending_actions`` (oldest first),
    ``age`` (their number; ``None`` with hidden timestamps), and ``transitions``, the
    undelayed transitions the step revealed.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        name: str,
        r: Optional[float] = None,
        delay: Delay = 0,
        action_delay: Delay = 0,
        fill: Union[str, int] = "random",
        timestamps: str = "revealed",
        max_episode_steps: Optional[int] = None,
        observation: str = "delayed",
        render_mode: Optional[str] = None,
    ):
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode: {render_mode!r} is not supported; use None or 'ansi'")
        self._core = _core.CoreEnv(
            name, r, delay, action_delay, fill, timestamps, max_episode_steps, observation
        )
        state, augmented, n_actions, self.max_delay = self._core.spaces()
        self.state_space = to_gym(state)
        self.observation_space = (
            augmented_box(self.state_space, augmented) if augmented is not None else self.state_space
        )
        self.action_space = gym.spaces.Discrete(n_actions)
        self.render_mode = render_mode
        self.spec = None
        self.name = name

    @property
    def gamma(self) -> float:
        """The task's discount factor."""
        return self._core.gamma()

    def describe_delay(self) -> str:
        """The delay in the command line's words."""
        return self._core.describe_delay()

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        seed = check_seed(seed)
        super().reset(seed=seed)
        return self._core.reset(seed)

    def step(self, action: Any):
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action.item()
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)):
            raise TypeError(f"action: expected an int, got {type(action).__name__}")
        if action < 0:
            raise ValueError(f"action {action} is out of range: actions are 0..{self.action_space.n - 1}")
        return self._core.step(int(action))

    def render(self):
        if self.render_mode == "ansi":
            return self._core.render()
        return None

    def __repr__(self):
        return f"DelayedEnv({self.name!r}, delay={self.describe_delay()})"


def make(
    name: str,
    r: Optional[float] = None,
    delay: Delay = 0,
    fill: Union[str, int] = "random",
    max_episode_steps: Optional[int] = None,
    **kwargs,
) -> DelayedEnv:
    """Task ``name`` (``delayrl.env_names()``) with parameter ``r`` (its default when
    ``None``), observed ``delay`` steps late.

    ``delay`` is an int or a random delay (``"uniform:3:7"``, ``"table:0.5,0.5"``,
    ``"markov:5:0.2"``); ``fill`` (``"random"``, or an action) chooses the actions pending
    at reset. Further keywords: ``action_delay``, ``timestamps`` (``"revealed"`` or
    ``"hidden"``), ``observation`` (``"delayed"`` or ``"augmented"``), ``render_mode``.
    """
    return DelayedEnv(name, r=r, delay=delay, fill=fill, max_episode_steps=max_episode_steps, **kwargs)


def register_envs():
    """Registers every classic task with Gymnasium as ``delayrl/<name>-v0`` (for example
    ``gymnasium.make("delayrl/cartpole-v0", delay=5)``); ``import delayrl`` does it."""
    for name in env_names():
        env_id = f"delayrl/{name}-v0"
        if env_id not in gym.registry:
            # The task's own time limit is inside the core, so Gymnasium adds none.
            gym.register(id=env_id, entry_point="delayrl._env:DelayedEnv", kwargs={"name": name})
