//! The tile-coded Q-network input (`ddqn.features = "tiles:T:B"`, `nn::tiles`): the code
//! itself, the sparse first layer and its gradient against candle's autograd on the dense
//! features, the configs that refuse it, and what it is for: Puddle World's `q*` finds the
//! goal with it and not without it (docs/design.md §5.41).

use candle_core::{Device, Tensor};
use delayrl::nn::{Mlp, Network, Tape, TileCode, Trainable, Workspace};
use delayrl::q::{Backend, Batch, Ddqn, DdqnConfig, QFeatures, Replay};
use delayrl::rng::{RngExt, Stream, seeded};

/// A fresh directory for one test, under the system's temporary directory, removed when
/// the test ends (the guard drops), so that runs of the suite leave nothing behind.
struct Scratch(std::path::PathBuf);

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn scratch(name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("delayrl-tiles-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

fn assert_close(a: &[f32], b: &[f32], rel: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= rel * scale, "{what}[{i}]: ours {x} vs candle {y} (scale {scale})");
    }
}

/// A code over `[0, 1] × [−2, 2]` with 3 tilings of 5 bins and `rest` passed-through inputs.
fn code(rest: usize) -> TileCode {
    TileCode::new(&[0.0, -2.0], &[1.0, 2.0], 3, 5, rest).unwrap()
}

/// Rows of a coded network's raw input: coordinates (some outside the box) and, after
/// them, blocks of 3 with one non-zero entry, like AMDP's one-hot pending actions.
fn inputs(rows: usize, rest: usize, seed: u64) -> Vec<f32> {
    let mut rng = seeded(seed, Stream::Replay);
    let mut x = vec![];
    for _ in 0..rows {
        x.push(rng.random_range(-0.1..1.1));
        x.push(rng.random_range(-2.5..2.5));
        let mut block = vec![0.0; rest];
        for b in 0..rest / 3 {
            // Not only ones: the passed-through values must scale their weights' gradient.
            block[3 * b + rng.random_range(0..3)] = rng.random_range(-1.5..1.5);
        }
        x.extend(block);
    }
    x
}

#[test]
fn each_tiling_activates_one_cell_and_nearby_states_share_most_of_them() {
    let c = code(0);
    assert_eq!((c.input_dim(), c.feature_dim()), (2, 3 * 36));
    let active = |x: [f32; 2]| {
        let (mut idx, mut val) = (vec![], vec![]);
        c.active(&x, &mut idx, &mut val);
        assert_eq!(val, vec![1.0; 3]);
        idx
    };
    let a = active([0.31, 0.1]);
    // One cell per tiling, each in its own block of 36, ascending.
    for (t, &i) in a.iter().enumerate() {
        assert!((36 * t..36 * (t + 1)).contains(&(i as usize)), "tiling {t}: feature {i}");
    }
    // A small move keeps most tiles; a move across the box keeps none.
    let near = active([0.32, 0.1]);
    assert!(a.iter().zip(&near).filter(|(x, y)| x == y).count() >= 2, "{a:?} vs {near:?}");
    let far = active([0.9, -1.9]);
    assert!(a.iter().zip(&far).all(|(x, y)| x != y), "{a:?} vs {far:?}");
    // Outside the box is its edge; a NaN is the lower edge; neither panics.
    assert_eq!(active([5.0, 9.0]), active([1.0, 2.0]));
    assert_eq!(active([f32::NAN, f32::NAN]), active([0.0, -2.0]));
}

#[test]
fn the_sparse_first_layer_matches_candle_on_the_dense_features() {
    for (case, rest) in [(0, 0), (1, 6)] {
        let c = code(rest);
        let net = Mlp::coded(c.clone(), &[32, 16], 4, &mut seeded(case, Stream::Init)).unwrap();
        assert_eq!(net.input_dim(), 2 + rest);
        let rows = 40;
        let x = inputs(rows, rest, case);
        let (mut out, mut ws) = (vec![], Workspace::default());
        net.predict(&x, rows, &mut out, &mut ws);
        let reference: Vec<f32> = net.forward_rows(&x, rows).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert_close(&out, &reference, 1e-5, &format!("case {case} output"));

        // The tape's output is predict's bit for bit, and its gradient is candle's.
        let mut tape = Tape::default();
        assert_eq!(net.forward_tape(&x, rows, &mut tape), out.as_slice());
        let mut rng = seeded(case, Stream::Policy);
        let dout: Vec<f32> = (0..rows * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut grads = vec![];
        net.backward(&mut tape, &dout, &mut grads);
        let g = Tensor::from_slice(&dout, (rows, 4), &Device::Cpu).unwrap();
        let loss = (net.forward_rows(&x, rows).unwrap() * g).unwrap().sum_all().unwrap();
        let all = loss.backward().unwrap();
        let reference: Vec<f32> = net
            .vars()
            .iter()
            .flat_map(|v| all.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap())
            .collect();
        let first_layer = 32 * c.feature_dim();
        assert!(reference[..first_layer].iter().any(|&v| v != 0.0), "case {case}: a vacuous first-layer gradient");
        assert_close(&grads, &reference, 1e-5, &format!("case {case} gradient"));
    }
}

#[test]
fn coded_ddqn_updates_on_both_backends_agree() {
    let cfg = DdqnConfig { learning_rate: 1e-3, ..DdqnConfig::default() };
    let make = |backend| {
        let mut rng = seeded(9, Stream::Init);
        let online = Mlp::coded(code(6), &[32, 32], 3, &mut rng).unwrap();
        let target = Mlp::coded(code(6), &[32, 32], 3, &mut rng).unwrap();
        Ddqn::with_backend(online, target, 0.99, cfg.clone(), backend).unwrap()
    };
    let (mut fused, mut reference) = (make(Backend::Fused), make(Backend::Candle));
    let (x, x2) = (inputs(300, 6, 1), inputs(300, 6, 2));
    let mut rng = seeded(9, Stream::Policy);
    let mut replay = Replay::new(8, 300);
    for (s, s2) in x.chunks_exact(8).zip(x2.chunks_exact(8)) {
        replay.push(s, rng.random_range(0..3), rng.random_range(-5.0..5.0), s2, rng.random_bool(0.1));
    }
    let mut batch = Batch::default();
    for step in 0..30 {
        replay.sample_into(64, &mut rng, &mut batch);
        let (a, b) = (fused.update(&batch).unwrap(), reference.update(&batch).unwrap());
        assert!((a - b).abs() <= 1e-5 * b.abs().max(1e-3), "loss at step {step}: {a} vs {b}");
    }
    assert_close(fused.q().theta(), reference.q().theta(), 1e-4, "weights after 30 updates");
    // A checkpoint of a coded network loads into one built from the same code.
    let dir = scratch("checkpoint");
    let path = dir.join("q.safetensors");
    fused.q().save(&path).unwrap();
    let mut loaded = Mlp::coded(code(6), &[32, 32], 3, &mut seeded(0, Stream::Init)).unwrap();
    loaded.load(&path).unwrap();
    assert_eq!(loaded.theta(), fused.q().theta());
    // One built from another code does not.
    let other = TileCode::new(&[0.0, -2.0], &[1.0, 2.0], 4, 5, 6).unwrap();
    let mut wrong = Mlp::coded(other, &[32, 32], 3, &mut seeded(0, Stream::Init)).unwrap();
    assert!(wrong.load(&path).is_err());
}

/// Runs the `delayrl` binary with `args`; its exit code, stdout and stderr.
fn delayrl(args: &[&str]) -> (Option<i32>, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_delayrl")).args(args).output().unwrap();
    (out.status.code(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

#[test]
fn coded_runs_load_for_evaluation_and_old_configs_load_as_raw() {
    let dir = scratch("load");
    let path = |name: &str| dir.join(name).display().to_string();
    // A `train` run of Puddle World records its code, and `eval` rebuilds it.
    let train = ["train", "--env", "puddle-world", "--method", "delayed-q", "--delay", "2", "--steps", "300"];
    let (code, _, err) = delayrl(&[&train[..], &["--out", &path("tiles")]].concat());
    assert_eq!(code, Some(0), "{err}");
    let config = std::fs::read_to_string(dir.join("tiles/config.toml")).unwrap();
    assert!(config.contains("features = \"tiles:4:10\""), "{config}");
    let (code, out, err) = delayrl(&["eval", &path("tiles"), "--steps", "200"]);
    assert_eq!(code, Some(0), "eval of a coded run: {err}");
    assert!(out.contains("return"), "{out}");
    // So does `train-q`'s, through `eval-q`.
    let (code, _, err) = delayrl(&["train-q", "--env", "puddle-world", "--steps", "300", "--out", &path("q")]);
    assert_eq!(code, Some(0), "{err}");
    let config = std::fs::read_to_string(dir.join("q/config.toml")).unwrap();
    assert!(config.contains("features = \"tiles:4:10\""), "{config}");
    let (code, _, err) = delayrl(&["eval-q", &path("q"), "--episodes", "1"]);
    assert_eq!(code, Some(0), "eval-q of a coded run: {err}");
    // A run trained raw whose config predates the key (no `features` line) loads raw,
    // not with today's default: its checkpoint's first layer has 2 inputs, not 484.
    let (code, _, err) = delayrl(&[&train[..], &["--set", "ddqn.features=\"raw\"", "--out", &path("old")]].concat());
    assert_eq!(code, Some(0), "{err}");
    let file = dir.join("old/config.toml");
    let config = std::fs::read_to_string(&file).unwrap();
    assert!(config.contains("features = \"raw\""), "{config}");
    std::fs::write(&file, config.replace("features = \"raw\"\n", "")).unwrap();
    let (code, _, err) = delayrl(&["eval", &path("old"), "--steps", "200"]);
    assert_eq!(code, Some(0), "eval of a pre-features raw run: {err}");
}

#[test]
fn bad_codes_and_configs_are_refused_in_one_line() {
    for (low, high, t, b) in [
        (vec![0.0], vec![f64::INFINITY], 2, 4),
        (vec![1.0], vec![1.0], 2, 4),
        (vec![0.0], vec![1.0], 0, 4),
        (vec![0.0; 9], vec![1.0; 9], 8, 100),
        (vec![0.0], vec![1.0], 4, usize::MAX),
    ] {
        let e = TileCode::new(&low, &high, t, b, 0).unwrap_err().to_string();
        assert!(!e.contains('\n') && e.starts_with("tile code:"), "{e}");
    }
    for bad in ["tiles", "tiles:4", "tiles:0:10", "tiles:4:x", "grid:4:10", ""] {
        let e = bad.parse::<QFeatures>().unwrap_err();
        assert!(e.contains("tiles:TILINGS:BINS"), "{bad}: {e}");
    }
    assert_eq!("tiles:4:10".parse::<QFeatures>(), Ok(QFeatures::Tiles { tilings: 4, bins: 10 }));
    assert_eq!(QFeatures::default_for("puddle-world"), QFeatures::Tiles { tilings: 4, bins: 10 });
    assert_eq!(QFeatures::default_for("cartpole"), QFeatures::Raw);

    let bin = env!("CARGO_BIN_EXE_delayrl");
    let dir = scratch("refused");
    for (env, features, expect) in [
        ("cartpole", "tiles:4:10", "finite bounds"),
        ("frozen-lake", "tiles:4:10", "vector state"),
        ("puddle-world", "tiles:2", "tiles:TILINGS:BINS"),
        ("puddle-world", "tiles:4:18446744073709551615", "fewer tilings or bins"),
    ] {
        let out = dir.join(format!("{env}-{}", features.replace(':', "_")));
        let run = std::process::Command::new(bin)
            .args(["train", "--env", env, "--method", "smbs", "--delay", "2", "--steps", "50"])
            .args(["--set", &format!("ddqn.features=\"{features}\"")])
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(2), "{env} {features}: {err}");
        assert!(err.contains("ddqn.features") && err.contains(expect), "{env} {features}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(!out.join("config.toml").exists(), "{env}: a refused config was written");
    }
    // The memory check counts the code's features, not the 2 raw inputs: 4 million
    // features into 4,096 units is about 16e9 weights per network copy.
    let out = dir.join("huge");
    let (code, _, err) = delayrl(&[
        "train",
        "--env",
        "puddle-world",
        "--method",
        "smbs",
        "--delay",
        "2",
        "--steps",
        "50",
        "--set",
        "ddqn.features=\"tiles:4:1000\"",
        "--set",
        "ddqn.hidden=[4096]",
        "--out",
        &out.display().to_string(),
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("ddqn.hidden") && err.trim().lines().count() == 1, "{err}");
    assert!(!out.join("config.toml").exists());
}

/// The greedy return of `train-q --env puddle-world --steps 60000` with the given
/// features, and the run directory's config.
fn puddle_q_star(features: Option<&str>, dir: &std::path::Path) -> (f64, String) {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_delayrl"));
    cmd.args(["train-q", "--env", "puddle-world", "--steps", "60000", "--eval-every", "10000", "--seed", "0"]);
    if let Some(f) = features {
        let file = dir.with_extension("toml");
        std::fs::write(&file, format!("features = \"{f}\"\n")).unwrap();
        cmd.arg("--ddqn").arg(file);
    }
    let run = cmd.arg("--out").arg(dir).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    (summary["best"]["mean_return"].as_f64().unwrap(), std::fs::read_to_string(dir.join("config.toml")).unwrap())
}

#[test]
fn puddle_world_q_star_finds_the_goal_with_tiles_and_not_on_raw_coordinates() {
    let dir = scratch("puddle");
    // The task's default is the tile code.
    let (tiles, _) = puddle_q_star(None, &dir.join("default"));
    let (raw, config) = puddle_q_star(Some("raw"), &dir.join("raw"));
    assert!(config.contains("features = \"raw\""), "{config}");
    // The goal is 26 moves away; every episode that misses it runs 1,000 steps.
    assert!(tiles > -100.0, "tiles: best greedy return {tiles}");
    assert!(raw < -900.0, "raw: best greedy return {raw}");
}
