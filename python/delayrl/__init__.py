"""delayrl: control when feedback arrives late.

At decision time ``t`` a delayed agent sees the state ``s_{t-d}`` and the ``d`` actions it
has sent since. This package gives Python the Rust core's exact delay semantics:

- :func:`make`: delayrl's tasks (Stormy Road, Frozen Lake, CartPole, Puddle World,
  Cliff) as Gymnasium environments behind the delay wrapper, also registered with
  Gymnasium as ``delayrl/<name>-v0``.
- :class:`delayrl.wrappers.Delayed`: the same wrapper around any Gymnasium environment.
- :func:`delayrl.vector.make`: many delayed tasks stepped in Rust threads.
- :func:`train`, :func:`load`, :class:`SMBS`: agents, and SMBS planning with your own
  batched model and Q-function.
- :mod:`delayrl.references`: exact beliefs and optimal policies on the tabular tasks.

Every semantic lives once, in the Rust core; these modules only translate.
"""

from . import _core
from ._env import DelayedEnv, env_names, make, register_envs
from .agents import SMBS, Generator, Policy, TableQ, TrueModel, load, train
from . import references, vector, wrappers

__version__ = _core.__version__

register_envs()

__all__ = [
    "DelayedEnv",
    "Generator",
    "Policy",
    "SMBS",
    "TableQ",
    "TrueModel",
    "env_names",
    "load",
    "make",
    "register_envs",
    "references",
    "train",
    "vector",
    "wrappers",
]
