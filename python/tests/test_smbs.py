"""delayrl.SMBS with user callables: the Rust loop's sampling, bookkeeping and statistics."""

import numpy as np
import pytest

import delayrl
from delayrl import SMBS, TableQ, TrueModel
from delayrl.references import q_star


@pytest.mark.parametrize("name,r,ends", [("frozen-lake", 0.3, True), ("stormy-road", 0.15, False), ("cliff", 0.1, True)])
def test_python_callables_give_the_native_planners_scores(name, r, ends):
    """The same model and Q, once as Python callables and once run natively, give
    bit-identical statistics from the same seed."""
    native_model, q = TrueModel(name, r), q_star(name, r)
    native_q = TableQ(q)
    calls = []

    def model(states, actions, rng):
        calls.append(len(states))
        assert states.dtype == np.int64 and actions.dtype == np.int64
        return native_model(states, actions, rng)

    def q_fn(states):
        return q[states]

    env = delayrl.make(name, r=r, delay=6)
    _, info = env.reset(seed=1)
    python, native = SMBS(m=40, alpha=0.5, seed=3), SMBS(m=40, alpha=0.5, seed=3)
    for _ in range(25):
        a = python.scores(info, model, q_fn)
        b = native.scores(info, native_model, native_q)
        for key in ("mean", "std", "score"):
            np.testing.assert_array_equal(a[key], b[key])
        action = python.act(info, model, q_fn)
        assert action == native.act(info, native_model, native_q)
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            _, info = env.reset()
    # From every state, including those next to a terminal one, so that paths end
    # mid-plan and the live-path bookkeeping is exercised.
    rng = np.random.default_rng(0)
    for state in range(q.shape[0]):
        info = {"delayed_obs": state, "pending_actions": list(rng.integers(0, q.shape[1], size=6)), "age": 6}
        a = python.scores(info, model, q_fn)
        b = native.scores(info, native_model, native_q)
        for key in ("mean", "std", "score"):
            np.testing.assert_array_equal(a[key], b[key])
    # The model is called with the live paths only: where paths can end (Stormy Road's
    # episodes only time out), some calls saw fewer than M.
    assert max(calls) == 40 and (min(calls) < 40) == ends


def test_statistics_match_a_numpy_recomputation_on_vector_states():
    """A numpy model on CartPole-sized vectors: the scores are Eq. 1 over the sampled
    paths, terminated paths frozen where they ended and counted as q = 0."""
    w = np.random.default_rng(0).normal(size=(4, 2)).astype(np.float32)
    seen = {"live": []}

    def model(states, actions, rng):
        seen["live"].append(len(states))
        noise = rng.normal(states.size).reshape(states.shape).astype(np.float32)
        nxt = states + 0.1 * (actions[:, None] - 0.5) + 0.05 * noise
        return nxt, np.abs(nxt[:, 0]) > 0.12

    def q(states):
        seen["final"] = states.copy()
        return states @ w

    info = {"delayed_obs": np.zeros(4, dtype=np.float32), "pending_actions": [1, 0, 1, 1, 0], "age": 5}
    got = SMBS(m=64, alpha=0.3, seed=5).scores(info, model, q)
    final = seen["final"]
    # A path is terminated exactly when its frozen state meets the terminal condition:
    # live paths never do, or the model would have ended them.
    terminated = np.abs(final[:, 0]) > 0.12
    values = (final @ w).astype(np.float64)
    values[terminated] = 0.0
    mean, std = values.mean(axis=0), values.std(axis=0, ddof=1)
    np.testing.assert_allclose(got["mean"], mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got["std"], std, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got["score"], mean - 0.3 * std, rtol=1e-9, atol=1e-12)
    # Terminated paths left the batch: later calls saw fewer states.
    assert seen["live"][0] == 64 and seen["live"][-1] < 64 and terminated.any()


def test_the_generator_is_seeded_and_only_lent_for_one_call():
    kept = []

    def model(states, actions, rng):
        kept.append(rng)
        return states, np.zeros(len(states), dtype=bool)

    planner = SMBS(m=4, alpha=0.0, seed=0)
    planner.scores({"delayed_obs": 0, "pending_actions": [0]}, model, lambda s: np.zeros((len(s), 2)))
    with pytest.raises(RuntimeError, match="lent for one model call"):
        kept[0].random()
    a, b = delayrl.Generator(7), delayrl.Generator(7)
    np.testing.assert_array_equal(a.random(5), b.random(5))


def test_callable_errors_are_clear():
    info = {"delayed_obs": 0, "pending_actions": [0, 1]}
    planner = SMBS(m=8, alpha=0.0)
    q = lambda s: np.zeros((len(s), 4))  # noqa: E731
    with pytest.raises(ValueError, match="next states returned for 8 states"):
        planner.scores(info, lambda s, a, rng: (s[:3], np.zeros(3, bool)), q)
    with pytest.raises(ZeroDivisionError):
        planner.scores(info, lambda s, a, rng: 1 / 0, q)
    with pytest.raises(ValueError, match="expected \\(8, n_actions\\)"):
        planner.scores(info, lambda s, a, rng: (s, np.zeros(len(s), bool)), lambda s: np.zeros((3, 2)))
    with pytest.raises(TypeError, match="model: expected a callable"):
        planner.scores(info, 3, q)
    with pytest.raises(ValueError, match="smbs.m"):
        SMBS(m=0)
