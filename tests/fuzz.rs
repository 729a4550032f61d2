//! Fuzzing the inputs a user types (issue 11): arbitrary `--set` overrides and grid files,
//! with keys from the config and made-up ones, sizes up to `u64::MAX`, NaN and infinities,
//! nesting and unicode. No input may panic; each is either a valid config or an error.
//! The number of cases is proptest's default here; `scripts/fuzz.sh` runs many more.

use proptest::prelude::*;

/// Keys a user might set: every real one (some nested), misspellings and nonsense.
const KEYS: [&str; 28] = [
    "env",
    "r",
    "delay",
    "method",
    "seed",
    "steps",
    "eval_every",
    "eval_steps",
    "final_eval_steps",
    "fill",
    "model",
    "select_by",
    "model_batch_size",
    "belief_refresh",
    "max_amdp_states",
    "smbs.m",
    "smbs.alpha",
    "ddqn.hidden",
    "ddqn.learning_rate",
    "ddqn.buffer_size",
    "ddqn.batch_size",
    "ddqn.target_update.polyak.tau",
    "ddqn.max_grad_norm",
    "gaussian.hidden",
    "gaussian.learning_rate",
    "gaussian.min_logvar",
    "env.x",
    "ddqn..hidden",
];

fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<u64>().prop_map(|v| v.to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        (0u64..2000).prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:e}")),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("\"cartpole\"".to_string()),
        Just("frozen-lake".to_string()),
        Just("smbs".to_string()),
        Just("optimal-amdp".to_string()),
        Just("exact-belief".to_string()),
        Just("{fixed = 3}".to_string()),
        prop::collection::vec(any::<u32>(), 0..4).prop_map(|v| format!("{v:?}")),
        prop::collection::vec(0usize..200, 1..3).prop_map(|v| format!("{v:?}")),
        "\\PC{0,12}",
        Just("{a = {b = [1, {c = 2}]}}".to_string()),
        Just("".to_string()),
    ]
}

fn key() -> impl Strategy<Value = String> {
    prop_oneof![4 => prop::sample::select(KEYS.to_vec()).prop_map(String::from), 1 => "[a-z_.é]{0,12}"]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), ..ProptestConfig::default() })]

    /// Any list of `--set KEY=VALUE` arguments gives a validated config or an error.
    #[test]
    fn set_overrides_never_panic(sets in prop::collection::vec((key(), value()), 0..6)) {
        let sets: Vec<String> = sets.into_iter().map(|(k, v)| format!("{k}={v}")).collect();
        if let Ok(cfg) = delayrl::config::train_config(None, &[], &sets) {
            // A config that validated also estimates its memory and builds its task.
            let task = cfg.task().unwrap();
            let (bytes, _) = cfg.memory_estimate(task.as_ref());
            prop_assert!(bytes.is_finite() && bytes >= 0.0);
        }
    }

    /// Arbitrary text as a `--set` argument (no `=`, many, unicode) is an error or a config.
    #[test]
    fn raw_set_text_never_panics(sets in prop::collection::vec("\\PC{0,30}", 0..4)) {
        let _ = delayrl::config::train_config(None, &[], &sets);
    }

    /// Grid files with arbitrary keys and value lists expand or fail, never panic.
    #[test]
    fn grid_files_never_panic(base in prop::collection::vec((key(), value()), 0..4),
                              grid in prop::collection::vec((key(), prop::collection::vec(value(), 0..3)), 0..3)) {
        let mut text = String::from("[base]\n");
        for (k, v) in &base {
            text += &format!("{k:?} = {v}\n");
        }
        text += "[grid]\n";
        for (k, vs) in &grid {
            text += &format!("{k:?} = [{}]\n", vs.join(", "));
        }
        let dir = std::env::temp_dir().join(format!("delayrl-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("grid-{}.toml", rand_suffix(&text)));
        std::fs::write(&path, &text).unwrap();
        if let Ok(file) = delayrl::sweep::GridFile::read(&path) {
            let _ = file.expand();
        }
        let _ = std::fs::remove_file(&path);
        // Empty once the case's file is gone; the suite leaves nothing in the temp dir.
        let _ = std::fs::remove_dir(&dir);
    }
}

/// Command-line words: the commands that stop after checking their input here (every
/// training command meets a non-empty `--out` or a missing directory), flags with and
/// without values, and garbage.
const WORDS: [&str; 34] = [
    "train",
    "train-q",
    "eval",
    "eval-q",
    "sweep",
    "reproduce",
    "envs",
    "--env",
    "cartpole",
    "frozen-lake",
    "atari-qbert",
    "--r",
    "-0.1",
    "1e309",
    "--delay",
    "18446744073709551615",
    "--method",
    "smbs",
    "--seed",
    "-1",
    "--steps",
    "0",
    "--set",
    "ddqn.hidden=[0]",
    "smbs.m=99999999999",
    "--scale",
    "tiny",
    "--only",
    "results,nope",
    "--jobs",
    "999",
    "--config",
    "é☃",
    "--",
];

fn cli_cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse::<u32>().ok()).map_or(200, |c| c / 20).max(50)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cli_cases(), ..ProptestConfig::default() })]

    /// Random argument vectors never panic or abort the binary: it exits 0, 1 or 2, and a
    /// failure ends with one error line on stderr.
    #[test]
    fn cli_arguments_never_panic(first in prop::sample::select(WORDS[..7].to_vec()),
                                 rest in prop::collection::vec(prop::sample::select(WORDS.to_vec()), 0..6)) {
        let words: Vec<&str> = std::iter::once(first).chain(rest).collect();
        // One directory per case, removed before the checks below.
        let dir = std::env::temp_dir()
            .join(format!("delayrl-fuzz-cli-{}-{}", std::process::id(), rand_suffix(&words.join(" "))));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("keep"), "").unwrap();
        let _lock = delayrl::io::lock_dir(&dir.join("locked")).unwrap();
        let mut args: Vec<String> = words.iter().map(|w| w.to_string()).collect();
        // Training never starts: its --out is taken, and reproduce's is locked by us.
        if matches!(args[0].as_str(), "train" | "train-q" | "sweep") {
            args.extend(["--out".into(), dir.display().to_string()]);
        }
        if args[0] == "reproduce" {
            args.extend(["--out".into(), dir.join("locked").display().to_string()]);
        }
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_delayrl")).args(&args).output().unwrap();
        drop(_lock);
        let _ = std::fs::remove_dir_all(&dir);
        let code = out.status.code();
        let err = String::from_utf8_lossy(&out.stderr);
        prop_assert!(matches!(code, Some(0..=2)), "{args:?}: exit {code:?}: {err}");
        prop_assert!(!err.contains("panicked"), "{args:?}: {err}");
        // A failure is one error line (progress lines may come before it), except where
        // clap shows the usage for a missing command.
        if code != Some(0) && !err.contains("Usage:") {
            let errors = err.lines().filter(|l| l.starts_with("error")).count();
            prop_assert_eq!(errors, 1, "{:?}: {}", args, err);
            prop_assert!(err.trim_end().lines().last().unwrap_or("").starts_with("error"), "{:?}: {}", args, err);
        }
    }
}

/// A file name per grid text, so parallel cases do not share a file.
fn rand_suffix(text: &str) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    text.hash(&mut h);
    std::thread::current().id().hash(&mut h);
    h.finish()
}

/// 1,500 cases per property in the suite; `PROPTEST_CASES` sets more (`scripts/fuzz.sh`).
fn cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(1_500)
}
