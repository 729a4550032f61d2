"""Gymnasium spaces from the core's space descriptions."""

import numpy as np
from gymnasium import spaces


def to_gym(desc):
    """A Gymnasium space from ``("discrete", n)``, ``("box", low, high, dtype)`` or
    ``("image", shape)``."""
    kind = desc[0]
    if kind == "discrete":
        return spaces.Discrete(int(desc[1]))
    if kind == "box":
        dtype = np.dtype(desc[3])
        low = np.asarray(desc[1], dtype=dtype)
        high = np.asarray(desc[2], dtype=dtype)
        return spaces.Box(low=low, high=high, dtype=dtype)
    if kind == "image":
        return spaces.Box(low=0, high=255, shape=tuple(desc[1]), dtype=np.uint8)
    raise ValueError(f"unknown space kind {kind!r}")


def augmented_box(state_space, size):
    """The box of ``observation="augmented"``: the state's features (a one-hot for a
    discrete state) followed by one one-hot block per pending-action slot."""
    if isinstance(state_space, spaces.Discrete):
        low = np.zeros(size, dtype=np.float32)
    else:
        low = np.full(size, -np.inf, dtype=np.float32)
        low[state_space.shape[0]:] = 0.0
    high = np.ones(size, dtype=np.float32)
    if not isinstance(state_space, spaces.Discrete):
        high[: state_space.shape[0]] = np.inf
    return spaces.Box(low=low, high=high, dtype=np.float32)


def check_seed(seed):
    """Gymnasium seeds are ints >= 0 (or None)."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed: expected an int >= 0 or None, got {type(seed).__name__}")
    if seed < 0 or seed >= 2**64:
        raise ValueError(f"seed: {seed} is outside 0..2**64")
    return int(seed)
