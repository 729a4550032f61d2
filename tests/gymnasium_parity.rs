//! Parity with Gymnasium 1.4.0, from golden files written by `scripts/gen-golden.sh`.

use delayrl::env::{Obs, Task};
use delayrl::envs::{CartPole, FrozenLake};
use delayrl::rng::{Stream, seeded};
use serde_json::Value;

fn golden(name: &str) -> Value {
    let path = format!("{}/tests/golden/{name}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn cartpole_r0_reproduces_gymnasium_trajectories() {
    let g = golden("cartpole_v1.json");
    assert_eq!(g["gymnasium"], "1.4.0");
    let task = CartPole::new(0.0).unwrap();
    let episodes = g["episodes"].as_array().unwrap();
    assert!(episodes.len() >= 20);
    let mut truncations = 0;
    let mut rng = seeded(0, Stream::Env);
    for (e, ep) in episodes.iter().enumerate() {
        let mut state = Obs::Vector(floats(&ep["initial_state"]));
        let steps = ep["steps"].as_array().unwrap();
        for (t, step) in steps.iter().enumerate() {
            let out = task.transition(&state, step["action"].as_u64().unwrap() as usize, &mut rng).unwrap();
            let next = out.next.as_slice().unwrap();
            // Gymnasium's observation is the f32 cast of its f64 state.
            for (ours, theirs) in next.iter().zip(floats(&step["obs"])) {
                assert!((*ours as f32 as f64 - theirs).abs() <= 1e-6, "episode {e} step {t}: obs {ours} vs {theirs}");
            }
            for (ours, theirs) in next.iter().zip(floats(&step["state"])) {
                assert!((ours - theirs).abs() <= 1e-9 * (1.0 + theirs.abs()), "episode {e} step {t}: state");
            }
            assert_eq!(out.reward, step["reward"].as_f64().unwrap());
            assert_eq!(out.terminated, step["terminated"].as_bool().unwrap(), "episode {e} step {t}");
            // Truncation is the time limit's: the 500th step of a live episode.
            let truncated = t + 1 >= task.max_episode_steps();
            assert_eq!(truncated, step["truncated"].as_bool().unwrap(), "episode {e} step {t}");
            truncations += truncated as usize;
            state = out.next;
        }
    }
    assert!(truncations >= 1, "the golden file exercises the time limit");
}

#[test]
fn cartpole_time_limit_truncates_at_step_500_like_gym_make() {
    use delayrl::env::Env;
    // The balancing controller of the golden file's last episodes keeps the pole up.
    let mut env = delayrl::envs::make("cartpole", Some(0.0)).unwrap();
    for seed in 0..3 {
        let mut obs = env.reset(Some(seed));
        for t in 1..=500 {
            let s = obs.as_slice().unwrap().to_vec();
            let step = env.step((s[2] + 0.5 * s[3] > 0.0) as usize).unwrap();
            assert!(!step.terminated, "seed {seed}: the controller balances");
            assert_eq!(step.truncated, t == 500, "seed {seed} step {t}");
            obs = step.obs;
        }
        assert!(env.step(0).is_err(), "stepping a finished episode is an error");
    }
}

#[test]
fn frozen_lake_gymnasium_mode_has_exactly_gymnasiums_table() {
    let g = golden("frozenlake8x8_P.json");
    for t in g["tables"].as_array().unwrap() {
        let r = t["r"].as_f64().unwrap();
        let table = FrozenLake::gymnasium(r).unwrap().table().unwrap();
        let p = t["P"].as_array().unwrap();
        assert_eq!(table.n_states(), p.len());
        for (s, by_action) in p.iter().enumerate() {
            for (a, entries) in by_action.as_array().unwrap().iter().enumerate() {
                let ours = table.row(s, a);
                let theirs = entries.as_array().unwrap();
                assert_eq!(ours.len(), theirs.len(), "r={r} s={s} a={a}");
                for (o, e) in ours.iter().zip(theirs) {
                    let e = e.as_array().unwrap();
                    assert_eq!(o.prob, e[0].as_f64().unwrap(), "r={r} s={s} a={a}: probability");
                    assert_eq!(o.next as u64, e[1].as_u64().unwrap(), "r={r} s={s} a={a}: next");
                    assert_eq!(o.reward, e[2].as_f64().unwrap(), "r={r} s={s} a={a}: reward");
                    assert_eq!(o.terminated, e[3].as_bool().unwrap(), "r={r} s={s} a={a}: terminated");
                }
            }
        }
    }
}
