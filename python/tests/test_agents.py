"""train → load → act, the run directory the CLI writes, and the exact references."""

import json
import subprocess

import numpy as np
import pytest

import delayrl
from delayrl.references import OptimalAmdp, exact_belief, q_star

CONFIG = {
    "env": "stormy-road",
    "delay": 3,
    "method": "smbs",
    "steps": 1500,
    "eval_every": 500,
    "eval_steps": 300,
    "final_eval_steps": 600,
    "seed": 4,
}
TIMING = ("wall_s", "train_steps_per_sec", "decisions_per_sec")


def untimed(summary):
    return {k: v for k, v in summary.items() if k not in TIMING}


def test_train_writes_the_cli_run_directory_and_load_acts_like_it(tmp_path, cli):
    summary = delayrl.train(CONFIG, out=tmp_path / "py")
    toml = tmp_path / "cfg.toml"
    toml.write_text("".join(f"{k} = {json.dumps(v)}\n" for k, v in CONFIG.items()))
    subprocess.run([cli, "train", "--config", str(toml), "--out", str(tmp_path / "cli")], check=True, capture_output=True)
    py, rs = tmp_path / "py", tmp_path / "cli"
    assert sorted(p.name for p in py.iterdir()) == sorted(p.name for p in rs.iterdir())
    for name in ("config.toml", "curve.csv", "q.safetensors", "model.safetensors"):
        assert (py / name).read_bytes() == (rs / name).read_bytes(), name
    assert untimed(json.loads((py / "summary.json").read_text())) == untimed(json.loads((rs / "summary.json").read_text()))
    assert untimed(summary) == untimed(json.loads((py / "summary.json").read_text()))
    # Training again into the same directory is refused, as on the command line.
    with pytest.raises(ValueError, match="exists|already"):
        delayrl.train(CONFIG, out=py)
    # A TOML path trains the same run.
    assert untimed(delayrl.train(str(toml))) == untimed(summary)

    a, b = delayrl.load(py, seed=2), delayrl.load(rs, seed=2)
    assert a.config["env"] == "stormy-road" and a.config["delay"] == 3
    env = delayrl.make("stormy-road", delay=3)
    _, info = env.reset(seed=8)
    total = 0.0
    for _ in range(300):
        action = a.act(info)
        assert action == b.act(info) and 0 <= action < env.action_space.n
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
        if terminated or truncated:
            _, info = env.reset()
    # The trained policy does better than always driving left into the swamp.
    env.reset(seed=8)
    worst = 0.0
    for _ in range(300):
        _, reward, terminated, truncated, _ = env.step(0)
        worst += reward
        if terminated or truncated:
            env.reset()
    assert total > worst


def test_q_star_and_the_optimal_amdp_agree_at_zero_delay():
    q = q_star("stormy-road", 0.1)
    opt = OptimalAmdp("stormy-road", 0, r=0.1)
    for s in range(q.shape[0]):
        np.testing.assert_allclose(opt.q_values(s, []), q[s], atol=1e-7)


def test_the_optimal_value_falls_with_the_delay_and_the_belief_is_a_distribution():
    values = [OptimalAmdp("frozen-lake", d, r=0.3).value(0, [1] * d) for d in range(3)]
    assert values[0] >= values[1] >= values[2] > 0
    probs, ended = exact_belief("frozen-lake", 0, [1, 2, 2], r=0.3)
    assert probs.shape == (64,) and abs(probs.sum() + ended - 1) < 1e-12 and (probs >= 0).all()
    # One step from the corner under "down" with slip 0.3 is a real spread.
    one, _ = exact_belief("frozen-lake", 0, [1], r=0.3)
    assert (one > 0).sum() >= 2


def test_the_hidden_timestamp_exact_belief_acts_on_every_step_of_the_episode(tmp_path):
    config = {
        "env": "frozen-lake",
        "delay": "uniform:1:4",
        "timestamps": "hidden",
        "method": "exact-belief",
        "steps": 1500,
        "eval_every": 500,
        "eval_steps": 300,
        "final_eval_steps": 300,
    }
    delayrl.train(config, out=tmp_path / "run")
    policy = delayrl.load(tmp_path / "run")
    env = delayrl.make("frozen-lake", delay="uniform:1:4", timestamps="hidden")
    _, info = env.reset(seed=3)
    assert info["age"] is None and info["episode_step"] == 0
    for t in range(1, 200):
        action = policy.act(info)
        assert 0 <= action < env.action_space.n
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            _, info = env.reset()
            assert info["episode_step"] == 0
    # The filter follows the episode step by step: a state without its step is refused.
    with pytest.raises(ValueError, match="episode step"):
        policy.act({**info, "episode_step": None})
