"""Agents from Python: train and load runs, and SMBS with your own model and Q."""

import json
import os
from collections.abc import Mapping
from typing import Any, Callable, Optional

import numpy as np

from . import _core

#: The planner's seeded generator, lent to a model callable for one call.
Generator = _core.Generator
#: The true dynamics of one of delayrl's tasks, as a model callable (run natively by SMBS).
TrueModel = _core.NativeModel
#: A tabular Q-function from an ``S × A`` array, as a Q callable (run natively by SMBS).
TableQ = _core.NativeQ


def train(config, out: Optional[str] = None, force: bool = False) -> dict:
    """Trains one run from a dict of config keys or a TOML path (the keys of ``delayrl
    train --config``), writing the CLI's run directory to ``out`` when given (``force``
    replaces one). Returns the run's summary."""
    out = None if out is None else os.fspath(out)
    if isinstance(config, (str, os.PathLike)):
        text = _core.train_toml(os.fspath(config), out, force)
    elif isinstance(config, Mapping):
        text = _core.train_json(json.dumps(dict(config)), out, force)
    else:
        raise TypeError(f"config: expected a dict or a TOML path, got {type(config).__name__}")
    return json.loads(text)


def _parts(info):
    if isinstance(info, Mapping):
        try:
            pending = [int(a) for a in info["pending_actions"]]
            return info["delayed_obs"], pending, info.get("age"), info.get("episode_step")
        except KeyError as e:
            raise ValueError(f"info: missing {e.args[0]!r}; pass the info dict a delayed env returns") from None
    raise TypeError(f"info: expected the info dict of a delayed env, got {type(info).__name__}")


class Policy:
    """A finished run's policy: ``act(info)`` chooses ``a_t`` from a delayed env's info
    dict (no exploration)."""

    def __init__(self, run_dir, seed: int = 0):
        self._core = _core.Policy(os.fspath(run_dir), seed)
        self.config = json.loads(self._core.config)

    def act(self, info) -> int:
        state, pending, age, episode_step = _parts(info)
        return self._core.act(state, pending, age, episode_step)


def load(run_dir, seed: int = 0) -> Policy:
    """The policy of the finished run in ``run_dir``; ``seed`` seeds its own draws."""
    return Policy(run_dir, seed)


class SMBS:
    """SMBS(M, α) with your own networks.

    ``model(states, actions, rng) -> (next_states, terminated)`` advances a batch of
    states (``int64 (k,)`` for discrete states, ``float32 (k, dim)`` for vectors) by one
    sampled step, drawing from ``rng`` (a :class:`Generator`; ``rng.numpy()`` gives a
    numpy generator); ``q(states) -> values`` of shape ``(M, A)``. The Rust loop samples
    the ``M`` paths, freezes those that terminate, and computes the mean, std and score
    of Eq. 1.
    """

    def __init__(self, m: int = 50, alpha: float = 0.01, seed: int = 0):
        self._core = _core.Planner(m, alpha, seed)
        self.m, self.alpha = m, alpha

    def scores(self, info, model: Callable, q: Callable) -> dict:
        """``{"mean", "std", "score"}`` per action for a delayed env's info dict."""
        state, pending, age, _ = _parts(info)
        return self._core.scores(state, pending, model, q, age)

    def act(self, info, model: Callable, q: Callable) -> int:
        """The action of Eq. 1: the highest score, the lowest index on ties."""
        state, pending, age, _ = _parts(info)
        return self._core.act(state, pending, model, q, age)
