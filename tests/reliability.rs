//! Reliability (issue 11): no panic or abort from any input, divergence caught and named,
//! exit codes, run directories that survive kills and corrupt files, one process per output
//! directory. Everything runs the release binary as a user would.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn delayrl(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_delayrl")).args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("delayrl-rel-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A short training run's flags.
const SMALL: [&str; 10] = [
    "--steps",
    "300",
    "--set",
    "eval_every=150",
    "--set",
    "eval_steps=50",
    "--set",
    "final_eval_steps=50",
    "--set",
    "ddqn.learning_starts=50",
];

#[test]
fn oversized_and_malformed_inputs_are_one_line_exit_2_and_write_nothing() {
    let dir = scratch("inputs");
    // (arguments, what the line must name); each with --out where it trains.
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["rollout", "--env", "cliff", "--delay", "18446744073709551615"], "delay"),
        (vec!["rollout", "--env", "cliff", "--delay", "100000000000"], "delay"),
        (vec!["bench-envs", "--steps", "10", "--delay", "18446744073709551615"], "delay"),
        (vec!["bench-envs", "--steps", "18446744073709551615"], "--steps"),
        (vec!["bench-smbs", "--delays", "100000000000"], "--delays"),
        (vec!["train", "--env", "cartpole", "--set", "ddqn.buffer_size=4611686018427387904"], "ddqn.buffer_size"),
        (vec!["train", "--env", "cartpole", "--set", "ddqn.buffer_size=1000000000000"], "ddqn.buffer_size"),
        (vec!["train", "--env", "cartpole", "--set", "ddqn.hidden=[1000000,1000000]"], "ddqn.hidden"),
        (vec!["train", "--env", "cartpole", "--set", "ddqn.hidden=[65536,65536]"], "GiB"),
        (vec!["train", "--env", "cartpole", "--set", "smbs.m=1000000000000"], "smbs.m"),
        (vec!["train", "--env", "cartpole", "--set", "ddqn.batch_size=1000000000000"], "ddqn.batch_size"),
        (vec!["train", "--env", "cartpole", "--seed", "18446744073709551615"], "--seed"),
        (vec!["train", "--env", "cartpole", "--r", "-0.1"], "r = -0.1"),
        (vec!["train", "--env", "cartpole", "--set", "env.x=3"], "env.x"),
        (vec!["train", "--env", "cartpole", "--set", "gaussian.learning_rate=inf"], "gaussian.learning_rate"),
        (vec!["train", "--env", "cartpole", "--set", "ddqn.learning_rate=nan"], "ddqn.learning_rate"),
        (vec!["train", "--env", "cartpole", "--set", "ddqn.huber_delta=inf"], "ddqn.huber_delta"),
        (vec!["train-q", "--env", "cartpole", "--seed", "18446744073709551615"], "seed"),
        (vec!["eval", "/nonexistent/run"], "summary.json"),
        (vec!["train", "--env", "cartpole", "--method", "nope"], "--method: unknown method 'nope'; known: smbs"),
        (vec!["reproduce", "--scale", "tiny", "--set", "stepz=3"], "--set stepz"),
        (vec!["reproduce", "--scale", "tiny", "--set", "steps=-1"], "--set steps"),
        (vec!["reproduce", "--scale", "tiny", "--set", "m=18446744073709551615"], "--set m"),
        (vec!["reproduce", "--scale", "tiny", "--set", "steps"], "KEY=VALUE"),
        (vec!["train", "--env", "frozen-lake", "--delay", "table:0.5,0.5", "--timestamps", "hidden"], "timestamps"),
        (
            vec!["train", "--env", "frozen-lake", "--delay", "uniform:1:9", "--method", "optimal-amdp"],
            "max_amdp_states",
        ),
        (vec!["train", "--env", "frozen-lake", "--delay", "markov:3:0.2", "--method", "optimal-amdp"], "i.i.d."),
        (
            vec![
                "train",
                "--env",
                "frozen-lake",
                "--delay",
                "2",
                "--action-delay",
                "uniform:0:1",
                "--method",
                "optimal-amdp",
            ],
            "action delay",
        ),
        (vec!["train", "--env", "frozen-lake", "--delay", "uniform:7:3"], "uniform:7:3"),
        (vec!["train", "--env", "frozen-lake", "--set", "delay=\"gauss:1\""], "is not a delay"),
        (vec!["train", "--env", "frozen-lake", "--set", "amdp_slots=100000"], "amdp_slots"),
        (vec!["eval", "/nonexistent/run", "--delay", "uniform:1"], "uniform:1"),
        (
            vec![
                "train",
                "--env",
                "stormy-road",
                "--delay",
                "uniform:1:3",
                "--method",
                "amdp",
                "--set",
                "amdp_slots=2",
            ],
            "amdp_slots",
        ),
        (vec!["train", "--env", "stormy-road", "--method", "smbs", "--set", "amdp_slots=9"], "amdp only"),
        (vec!["train", "--env", "stormy-road", "--method", "smbs", "--set", "amdp_actions=\"index\""], "amdp only"),
        (vec!["train", "--env", "stormy-road", "--method", "amdp", "--set", "amdp_actions=\"binary\""], "amdp_actions"),
        (vec!["train", "--env", "stormy-road", "--set", "smbs.m=\"many\""], "smbs.m: invalid type"),
        (vec!["train", "--env", "stormy-road", "--set", "delay=-3"], "negative"),
        (vec!["train", "--resume"], "no config.toml"),
    ];
    for (k, (args, needle)) in cases.iter().enumerate() {
        let out = dir.join(format!("out{k}"));
        let mut args = args.clone();
        if matches!(args[0], "train" | "train-q" | "reproduce") {
            args.extend(["--out", s(&out)]);
        }
        let (code, _, err) = delayrl(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: one line, got {err}");
        assert!(err.contains(needle), "{args:?} should name {needle}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn divergence_stops_the_run_names_it_exits_1_and_leaves_no_checkpoint() {
    let dir = scratch("diverge");
    let run = dir.join("run");
    let mut args = vec!["train", "--env", "cartpole", "--set", "ddqn.learning_rate=1e30", "--out", s(&run)];
    args.extend(SMALL);
    let (code, _, err) = delayrl(&args);
    assert_eq!(code, 1, "a divergence is a run-time failure: {err}");
    assert!(err.contains("q diverged at step") && err.contains("not finite"), "{err}");
    let summary = std::fs::read_to_string(run.join("summary.json")).unwrap();
    assert!(summary.contains("\"diverged\""), "{summary}");
    for f in ["q.safetensors", "model.safetensors"] {
        assert!(!run.join(f).exists(), "a diverged run keeps no {f}");
    }
    let (code, _, err) = delayrl(&["eval", s(&run)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("diverged"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn small_grid(dir: &Path) -> PathBuf {
    let grid = dir.join("grid.toml");
    std::fs::write(
        &grid,
        "[base]\nenv = \"stormy-road\"\ndelay = 2\nsteps = 600\neval_every = 300\neval_steps = 100\nfinal_eval_steps = 200\n\"ddqn.learning_starts\" = 100\n\
         [grid]\nmethod = [\"smbs\", \"delayed-q\", \"amdp\"]\nseed = [0, 1]\n",
    )
    .unwrap();
    grid
}

#[test]
fn a_corrupt_summary_is_redone_with_a_warning_and_the_finished_runs_are_not() {
    let dir = scratch("corrupt");
    let grid = small_grid(&dir);
    let out = dir.join("out");
    let (code, _, err) = delayrl(&["sweep", s(&grid), "--out", s(&out), "--jobs", "2"]);
    assert_eq!(code, 0, "{err}");
    let csv = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    let before = common::finished_runs(&out);
    assert_eq!(before.len(), 6);
    // What a power loss can leave: an empty summary.
    let victim = &before[2].0;
    std::fs::write(out.join("runs").join(victim).join("summary.json"), "").unwrap();
    let (code, _, err) = delayrl(&["sweep", s(&grid), "--out", s(&out), "--jobs", "2"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning") && err.contains(victim.as_str()), "the redo is announced: {err}");
    let after = common::finished_runs(&out);
    for ((id, t0), (_, t1)) in before.iter().zip(&after) {
        if id == victim {
            assert_ne!(t0, t1, "the corrupt run was redone");
        } else {
            assert_eq!(t0, t1, "{id} was finished and must not be retrained");
        }
    }
    assert_eq!(std::fs::read_to_string(out.join("runs.csv")).unwrap(), csv, "the redone run gives the same row");

    // A summary of another layout version is redone too, with a warning.
    let old = &after[4].0;
    let path = out.join("runs").join(old).join("summary.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let current = format!("\"format\": {}", delayrl::train::FORMAT);
    assert!(text.contains(&current), "{text}");
    std::fs::write(&path, text.replace(&current, "\"format\": 0")).unwrap();
    let (code, _, err) = delayrl(&["sweep", s(&grid), "--out", s(&out), "--jobs", "2"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains(&format!("layout version 0 (now {})", delayrl::train::FORMAT)) && err.contains(old.as_str()),
        "{err}"
    );
    let again = common::finished_runs(&out);
    for ((id, t0), (_, t1)) in after.iter().zip(&again) {
        assert_eq!(id == old, t0 != t1, "{id}: only the old-format run is redone");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_second_process_on_the_same_out_is_refused_naming_the_holder() {
    let dir = scratch("lock");
    let grid = small_grid(&dir);
    let out = dir.join("out");
    let _held = delayrl::io::lock_dir(&out).unwrap();
    let (code, _, err) = delayrl(&["sweep", s(&grid), "--out", s(&out)]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains(&format!("in use by process {}", std::process::id())), "{err}");
    assert!(!out.join("runs").exists(), "nothing was started");
    let (code, _, err) = delayrl(&["reproduce", "--scale", "tiny", "--out", s(&out)]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("in use by process"), "{err}");
    // The refused processes left the holder's PID in place; releasing the lock empties it,
    // so no stale PID is left behind, and the directory can be locked again.
    assert_eq!(std::fs::read_to_string(out.join(".lock")).unwrap(), std::process::id().to_string());
    drop(_held);
    assert_eq!(std::fs::read_to_string(out.join(".lock")).unwrap(), "", "a released lock keeps no PID");
    drop(delayrl::io::lock_dir(&out).unwrap());
    std::fs::remove_dir_all(&dir).unwrap();
}

fn train_small(out: &Path, extra: &[&str]) -> (i32, String, String) {
    let mut args = vec!["train", "--env", "frozen-lake", "--delay", "2", "--out", s(out)];
    args.extend(SMALL);
    args.extend(extra);
    delayrl(&args)
}

#[test]
fn a_run_directory_must_be_finished_complete_and_consistent_to_evaluate() {
    let dir = scratch("rundir");
    let run = dir.join("run");
    assert_eq!(train_small(&run, &[]).0, 0);
    let (code, first, _) = delayrl(&["eval", s(&run)]);
    assert_eq!(code, 0);
    let (code, _, err) = delayrl(&["eval-q", s(&run)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("delayrl eval`"), "eval-q names eval for a train run: {err}");
    let mode =
        std::os::unix::fs::PermissionsExt::mode(&std::fs::metadata(run.join("q.safetensors")).unwrap().permissions());
    assert_eq!(mode & 0o777, 0o644, "checkpoints are readable like every other result");
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();

    // An empty config is not all defaults.
    std::fs::write(run.join("config.toml"), "").unwrap();
    let (code, _, err) = delayrl(&["eval", s(&run)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("config.toml") && err.contains("is missing"), "{err}");
    // A config that disagrees with its summary (delay 5 instead of 2) is refused.
    std::fs::write(run.join("config.toml"), config.replace("delay = 2", "delay = 5")).unwrap();
    let (code, _, err) = delayrl(&["eval", s(&run)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("summary.json says"), "{err}");
    std::fs::write(run.join("config.toml"), &config).unwrap();

    // A killed run (no summary) is refused by eval, which names --resume and --force.
    std::fs::remove_file(run.join("summary.json")).unwrap();
    let (code, _, err) = delayrl(&["eval", s(&run)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--resume") && err.contains("--force"), "{err}");
    // --resume redoes it from its own config: the same numbers as before.
    let (code, _, err) = delayrl(&["train", "--resume", "--out", s(&run)]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(delayrl(&["eval", s(&run)]).1, first, "the resumed run is the same run");
    // A finished run is not resumed, nor overwritten without --force.
    let (code, _, err) = delayrl(&["train", "--resume", "--out", s(&run)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("finished"), "{err}");
    let (code, _, err) = train_small(&run, &[]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("already exists") && err.contains("--force"), "{err}");
    let (code, _, err) = train_small(&run, &["--force", "--seed", "1"]);
    assert_eq!(code, 0, "{err}");
    assert!(std::fs::read_to_string(run.join("config.toml")).unwrap().contains("seed = 1"));
    // --force replaces only a run directory.
    let other = dir.join("not-a-run");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "keep me").unwrap();
    let (code, _, err) = train_small(&other, &["--force"]);
    assert_eq!(code, 2, "{err}");
    assert!(other.join("notes.txt").is_file());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_checkpoint_of_another_shape_names_the_tensor() {
    let dir = scratch("shape");
    let (cart, lake) = (dir.join("cart"), dir.join("lake"));
    for (out, env) in [(&cart, "cartpole"), (&lake, "frozen-lake")] {
        let (code, _, err) = delayrl(&[
            "train-q",
            "--env",
            env,
            "--steps",
            "300",
            "--eval-every",
            "300",
            "--eval-episodes",
            "1",
            "--out",
            s(out),
        ]);
        assert_eq!(code, 0, "{err}");
    }
    // Each evaluator names the other for the other's directories.
    let (code, _, err) = delayrl(&["eval", s(&cart)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("eval-q"), "{err}");
    // A well-formed checkpoint, of a network with 64 inputs instead of 4.
    std::fs::copy(lake.join("q.safetensors"), cart.join("q.safetensors")).unwrap();
    let (code, _, err) = delayrl(&["eval-q", s(&cart)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("l0.weight") && err.contains("[64, 64]") && err.contains("[64, 4]"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_finished_run_is_reused_only_for_the_config_that_made_it() {
    let dir = scratch("keyed");
    let grid = small_grid(&dir);
    let out = dir.join("out");
    assert_eq!(delayrl(&["sweep", s(&grid), "--out", s(&out)]).0, 0);
    let first = common::finished_runs(&out);
    let csv = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    // The same config again: every run is cached, none rewritten.
    let (code, _, err) = delayrl(&["sweep", s(&grid), "--out", s(&out)]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("6 runs cached, 0 new to run"), "{err}");
    assert!(!err.contains("redone"), "nothing was redone: {err}");
    assert_eq!(common::finished_runs(&out), first);
    // Another config: every run is redone, and runs.csv names the new config.
    let (code, _, err) = delayrl(&["sweep", s(&grid), "--out", s(&out), "--set", "final_eval_steps=150"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("0 runs cached, 6 redone: config changed, 0 new to run"), "{err}");
    let redone = common::finished_runs(&out);
    assert!(first.iter().zip(&redone).all(|(a, b)| a.1 != b.1), "every run was retrained");
    let csv2 = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    let col = |text: &str, name: &str| -> Vec<String> {
        let mut r = csv::Reader::from_reader(text.as_bytes());
        let k = r.headers().unwrap().iter().position(|h| h == name).unwrap();
        r.records().map(|rec| rec.unwrap()[k].to_string()).collect()
    };
    assert!(csv2.lines().next().unwrap().contains("final_eval_steps,fill,config"), "{csv2}");
    assert_ne!(col(&csv, "config"), col(&csv2, "config"), "the config hash changed");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn slurm_flags_are_checked_before_anything_is_written() {
    let dir = scratch("slurm-flags");
    let grid = dir.join("grid.toml");
    std::fs::write(&grid, "[base]\nenv = \"stormy-road\"\nsteps = 300\n[grid]\nseed = [0, 1]\n").unwrap();
    let out = dir.join("out");
    let (g, o) = (s(&grid), s(&out));
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["sweep", g, "--out", o, "--slurm-dry-run", "--slurm-opt", "cpu"], "not an sbatch option"),
        (vec!["sweep", g, "--out", o, "--slurm-dry-run", "--slurm-opt", "--array=0-3"], "--array"),
        (vec!["sweep", g, "--out", o, "--only-missing"], "go with --slurm"),
        (vec!["sweep", g, "--out", o, "--slurm", "--collect"], "--collect"),
        (vec!["sweep", g, "--out", o, "--slurm", "--runs-per-task", "0"], "--runs-per-task"),
        (vec!["sweep-task", g, "--out", o, "--index", "2"], "--index: 2 is past the last array task"),
        (vec!["reproduce", "--scale", "tiny", "--out", o, "--slurm-opt", "--time=1"], "go with --slurm"),
    ];
    for (args, needle) in cases {
        let (code, _, err) = delayrl(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: one line, got {err}");
        assert!(err.contains(needle), "{args:?} should name {needle}: {err}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    // A dry run writes the script and the snapshot, and submits nothing.
    let (code, stdout, err) = delayrl(&["sweep", g, "--out", o, "--slurm-dry-run", "--runs-per-task", "2"]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("(1 array tasks)"), "{stdout}");
    let script = std::fs::read_to_string(out.join("slurm").join("sweep.sbatch")).unwrap();
    assert!(
        script.contains("#SBATCH --array=0\n") && script.contains("sweep-task") && script.contains("--runs-per-task 2")
    );
    let collect = std::fs::read_to_string(out.join("slurm").join("collect.sbatch")).unwrap();
    assert!(collect.contains("--collect") && !collect.contains("--dependency"), "{collect}");
    assert!(stdout.contains("sbatch --dependency=afterany:$job"), "{stdout}");
    std::fs::remove_dir_all(&dir).unwrap();
}
