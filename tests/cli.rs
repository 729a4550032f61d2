//! The command line as a user meets it.

use std::process::Command;

fn delayrl(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_delayrl")).args(args).output().unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8(out.stdout).unwrap(), String::from_utf8(out.stderr).unwrap())
}

#[test]
fn envs_lists_every_task_with_its_parameter() {
    let (code, out, _) = delayrl(&["envs"]);
    assert_eq!(code, 0);
    for line in ["stormy-road   r         0.1  0.05/0.1/0.15", "cliff         slip     0.05  0.05/0.2", "Box(4, F32)"] {
        assert!(out.contains(line), "missing {line:?} in\n{out}");
    }
}

#[test]
fn rollout_prints_one_row_per_episode_and_is_deterministic() {
    let args = [
        "rollout",
        "--env",
        "cartpole",
        "--r",
        "0.2",
        "--delay",
        "5",
        "--policy",
        "random",
        "--episodes",
        "4",
        "--seed",
        "9",
    ];
    let (code, out, err) = delayrl(&args);
    assert_eq!(code, 0, "{err}");
    let rows: Vec<&str> = out.lines().filter(|l| l.ends_with("terminated") || l.ends_with("truncated")).collect();
    assert_eq!(rows.len(), 4, "{out}");
    assert_eq!(delayrl(&args).1, out, "same seed, same output");
    let other = delayrl(&["rollout", "--env", "cartpole", "--r", "0.2", "--episodes", "4", "--seed", "10"]).1;
    assert_ne!(other, out);
    // A fixed push right under no noise gives the same episode every time.
    let (_, fixed, _) =
        delayrl(&["rollout", "--env", "frozen-lake", "--r", "0", "--policy", "fixed:2", "--episodes", "2"]);
    assert!(fixed.contains("mean return 0.000"), "{fixed}");
}

#[test]
fn bad_input_is_one_line_on_stderr_and_exit_code_2() {
    let cases: &[&[&str]] = &[
        &["rollout", "--env", "nope"],
        &["rollout", "--env", "cliff", "--r", "2"],
        &["rollout", "--env", "cliff", "--r", "abc"],
        &["rollout", "--env", "cliff", "--policy", "fixed:9"],
        &["rollout", "--env", "cliff", "--policy", "greedy"],
        &["rollout", "--env", "cliff", "--fill", "fixed:4"],
        &["rollout", "--env", "cliff", "--episodes", "0"],
        &["rollout", "--env", "cliff", "--delay", "-1"],
        &["rollout", "--bogus"],
        &["frobnicate"],
    ];
    for args in cases {
        let (code, out, err) = delayrl(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?} wrote to stdout: {out}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.starts_with("error:"), "{args:?}: {err}");
    }
    // No subcommand at all shows the help, still as a failure.
    let (code, _, err) = delayrl(&[]);
    assert_eq!(code, 2);
    assert!(err.contains("Usage: delayrl"), "{err}");
}

#[test]
fn train_q_writes_its_files_and_eval_q_reads_them() {
    let dir = std::env::temp_dir().join(format!("delayrl-cli-trainq-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("run");
    let out_s = out.to_str().unwrap();
    let (code, stdout, err) = delayrl(&[
        "train-q",
        "--env",
        "cartpole",
        "--r",
        "0",
        "--steps",
        "1500",
        "--eval-every",
        "500",
        "--eval-episodes",
        "2",
        "--out",
        out_s,
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("best mean return"), "{stdout}");
    for f in ["config.toml", "q.safetensors", "curve.csv", "summary.json"] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let curve = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    assert!(curve.starts_with("step,mean_return"), "{curve}");
    assert_eq!(curve.lines().count(), 4, "header + 3 evaluations");
    let (code, stdout, err) = delayrl(&["eval-q", out_s, "--episodes", "3"]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("mean return"), "{stdout}");

    // The output directory is never overwritten.
    let (code, _, err) = delayrl(&["train-q", "--env", "cartpole", "--steps", "10", "--out", out_s]);
    assert_eq!(code, 2);
    assert!(err.contains("already exists"), "{err}");
    // A corrupt checkpoint is a one-line error naming the file.
    std::fs::write(out.join("q.safetensors"), b"garbage").unwrap();
    let (code, _, err) = delayrl(&["eval-q", out_s]);
    assert_eq!((code, err.trim_end().lines().count()), (2, 1), "{err}");
    assert!(err.contains("q.safetensors"), "{err}");
    // A checkpoint of another shape is an error naming the tensor.
    let cfg = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(cfg.contains("env = \"cartpole\"") && cfg.contains("r = 0.0"), "{cfg}");
    std::fs::write(
        out.join("config.toml"),
        cfg.replace("\"cartpole\"", "\"frozen-lake\"").replace("r = 0.0", "r = 0.1"),
    )
    .unwrap();
    let (code, _, err) = delayrl(&["eval-q", out_s]);
    assert_eq!(code, 2);
    assert!(err.contains("unreadable") || err.contains("l0.weight"), "{err}");
    // Bad hyperparameters name the key, and nothing is written.
    let toml = dir.join("bad.toml");
    std::fs::write(&toml, "learning_rate = -1\n").unwrap();
    let fresh = dir.join("fresh");
    let (code, _, err) =
        delayrl(&["train-q", "--env", "cartpole", "--out", fresh.to_str().unwrap(), "--ddqn", toml.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("ddqn.learning_rate"), "{err}");
    assert!(!fresh.exists());
    std::fs::write(&toml, "learning_rat = 0.1\n").unwrap();
    let (code, _, err) =
        delayrl(&["train-q", "--env", "cartpole", "--out", fresh.to_str().unwrap(), "--ddqn", toml.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("learning_rat"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
