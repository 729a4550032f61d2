"""Many delayed tasks as one Gymnasium ``VectorEnv``, stepped in Rust threads."""

from typing import Optional, Union

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from . import _core
from ._spaces import check_seed, to_gym

try:
    from gymnasium.vector import AutoresetMode

    _NEXT_STEP = AutoresetMode.NEXT_STEP
except ImportError:  # Gymnasium 1.0 names the mode by string.
    _NEXT_STEP = "next_step"

Delay = Union[int, str]


class DelayedVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of a delayed task. Sub-environment ``i`` is seeded with
    ``seed + i``; each thread steps whole sub-environments, so results are the same for
    every ``threads``. Episodes restart in Gymnasium's ``NEXT_STEP`` autoreset mode.
    ``infos`` holds ``pending_actions`` (``num_envs × max delay``, ``-1`` past each row's
    actions) and ``age``.
    """

    metadata = {"autoreset_mode": _NEXT_STEP}

    def __init__(
        self,
        name: str,
        num_envs: int,
        r: Optional[float] = None,
        delay: Delay = 0,
        action_delay: Delay = 0,
        fill="random",
        timestamps: str = "revealed",
        max_episode_steps: Optional[int] = None,
        threads: int = 1,
    ):
        self._core = _core.CoreVectorEnv(
            name, num_envs, r, delay, action_delay, fill, timestamps, max_episode_steps, threads
        )
        state, n_actions, self.max_delay = self._core.spaces()
        self.num_envs = num_envs
        self.single_observation_space = to_gym(state)
        self.single_action_space = gym.spaces.Discrete(n_actions)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.threads = threads

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        seed = check_seed(seed)
        super().reset(seed=seed)
        return self._core.reset(seed)

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        return self._core.step(actions)


def make(name: str, num_envs: int, **kwargs) -> DelayedVectorEnv:
    """``num_envs`` delayed copies of task ``name``; keywords as :func:`delayrl.make`,
    plus ``threads`` (default 1). A classic task's step takes a fraction of a microsecond,
    less than starting a thread, so more threads paid nothing measurable even at 1,024
    sub-environments on the 2-core machine (``scripts/bench_python.py``); they are there
    for results that must not depend on them, and for heavier tasks."""
    return DelayedVectorEnv(name, num_envs, **kwargs)
