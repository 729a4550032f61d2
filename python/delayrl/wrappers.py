"""The delay wrapper around any Gymnasium environment."""

from typing import Any, Optional, Union

import gymnasium as gym
import numpy as np

from . import _core
from ._spaces import check_seed

Delay = Union[int, str]


class Delayed(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``env`` with its actions delayed ``action_delay`` steps on their way in and its
    results (observation, reward, termination, info) ``obs_delay`` steps on their way out.

    The Rust core runs the delay; Python objects travel through it as tokens, so any
    observation and action space works (Discrete, Box, MultiDiscrete, Dict, ...). The
    ``fill`` actions pending at reset are ``"random"`` (sampled with the core's seeded
    generator: for a Discrete space exactly the Rust wrapper's draws, for any other space
    a private copy of the space seeded by them) or one given action.

    ``step`` returns the newest result that has arrived; ``info`` holds ``delayed_obs``,
    ``pending_actions`` (sent, effect not yet seen; oldest first), ``age`` and
    ``transitions``: each undelayed ``(state, action, reward, next_state, terminated,
    truncated, info)`` the step revealed, where ``info`` is the inner step's own.
    ``reset``'s ``seed`` and ``options`` are passed on to the inner env.
    """

    def __init__(
        self,
        env: gym.Env,
        obs_delay: Delay = 0,
        action_delay: Delay = 0,
        fill: Any = "random",
        timestamps: str = "revealed",
    ):
        gym.utils.RecordConstructorArgs.__init__(
            self, obs_delay=obs_delay, action_delay=action_delay, fill=fill, timestamps=timestamps
        )
        gym.Wrapper.__init__(self, env)
        space = env.action_space
        if isinstance(space, gym.spaces.Discrete):
            discrete = (int(space.n), int(space.start))
            fill_arg = fill
            if not (isinstance(fill, str) and fill == "random"):
                if not space.contains(np.int64(fill) if isinstance(fill, (int, np.integer)) else fill):
                    raise ValueError(f"fill: {fill!r} is not an action of {space}; use 'random' or an action")
                fill_arg = int(fill) - int(space.start)
            fill_action = None
        else:
            discrete = None
            fill_arg = "random"
            fill_action = None
            if not (isinstance(fill, str) and fill == "random"):
                if not space.contains(fill):
                    raise ValueError(f"fill: {fill!r} is not an action of {space}; use 'random' or an action")
                fill_action = fill
        self._core = _core.DelayedAdapter(env, obs_delay, action_delay, fill_arg, timestamps, discrete, fill_action)
        self.max_delay = self._core.delay()

    def describe_delay(self) -> str:
        """The delay in the command line's words."""
        return self._core.describe_delay()

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        seed = check_seed(seed)
        return self._core.reset(seed, options)

    def step(self, action: Any):
        return self._core.step(action)
