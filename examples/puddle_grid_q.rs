//! Is Puddle World learnable within the paper's 1e5 steps? A diagnostic for issue 10
//! (docs/design.md §5.41), not part of the library: tabular Double Q-learning on an `N × N`
//! grid over the unit square, values initialised at 0 (optimistic: every return is
//! negative), ε-greedy, undelayed, five seeds, with a greedy evaluation of 5 episodes every
//! 20,000 steps.
//!
//! `cargo run --release --example puddle_grid_q -- N ALPHA EPSILON`, e.g. `-- 10 0.2 0.1`.

use delayrl::env::Obs;
use delayrl::rng::{RngExt, Stream, seeded};

const STEPS: usize = 100_000;
const EVAL_EVERY: usize = 20_000;
const GAMMA: f64 = 0.99;

/// The grid cell of a position in the unit square.
fn cell(obs: &Obs, n: usize) -> Result<usize, String> {
    let Obs::Vector(v) = obs else { return Err(format!("expected a position, got {obs}")) };
    let bin = |x: f64| ((x * n as f64) as usize).min(n - 1);
    Ok(bin(v[0]) * n + bin(v[1]))
}

/// The greedy action of `qa + qb`, the lowest index on ties.
fn greedy(qa: &[f64], qb: &[f64], s: usize, na: usize) -> usize {
    let v = |a: usize| qa[s * na + a] + qb[s * na + a];
    (0..na).fold(0, |best, a| if v(a) > v(best) { a } else { best })
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: puddle_grid_q N ALPHA EPSILON (e.g. 10 0.2 0.1)";
    let [n, alpha, epsilon] = args.as_slice() else { return Err(usage.into()) };
    let n: usize = n.parse().map_err(|_| usage)?;
    let (alpha, epsilon): (f64, f64) = (alpha.parse().map_err(|_| usage)?, epsilon.parse().map_err(|_| usage)?);
    if n == 0 {
        return Err(usage.into());
    }
    for seed in 0..5u64 {
        let mut env = delayrl::envs::make("puddle-world", None).map_err(|e| e.to_string())?;
        let na = env.num_actions();
        let mut rng = seeded(seed, Stream::Policy);
        let (mut qa, mut qb) = (vec![0.0f64; n * n * na], vec![0.0f64; n * n * na]);
        let mut obs = env.reset(Some(seed));
        let mut evals = vec![];
        for t in 0..STEPS {
            let s = cell(&obs, n)?;
            let a = if rng.random::<f64>() < epsilon { rng.random_range(0..na) } else { greedy(&qa, &qb, s, na) };
            let step = env.step(a).map_err(|e| e.to_string())?;
            let s2 = cell(&step.obs, n)?;
            // Double Q: one table picks the next action, the other values it.
            let (learn, judge) = if rng.random::<bool>() { (&mut qa, &qb) } else { (&mut qb, &qa) };
            let next = (0..na).fold(0, |b, x| if learn[s2 * na + x] > learn[s2 * na + b] { x } else { b });
            let target = step.reward + if step.terminated { 0.0 } else { GAMMA * judge[s2 * na + next] };
            learn[s * na + a] += alpha * (target - learn[s * na + a]);
            obs = if step.terminated || step.truncated { env.reset(None) } else { step.obs };
            if (t + 1) % EVAL_EVERY == 0 {
                let mut eval = delayrl::envs::make("puddle-world", None).map_err(|e| e.to_string())?;
                let mut total = 0.0;
                for e in 0..5 {
                    let mut o = eval.reset(Some(1000 + e));
                    loop {
                        let st = eval.step(greedy(&qa, &qb, cell(&o, n)?, na)).map_err(|e| e.to_string())?;
                        total += st.reward;
                        if st.terminated || st.truncated {
                            break;
                        }
                        o = st.obs;
                    }
                }
                evals.push(format!("{:.0}", total / 5.0));
            }
        }
        println!("grid {n}x{n}, alpha {alpha}, epsilon {epsilon}, seed {seed}: {}", evals.join(", "));
    }
    Ok(())
}
