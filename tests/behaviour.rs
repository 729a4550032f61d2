//! Golden behaviour: the outputs of the main commands, recorded from the code before the
//! one-learning-stack restructuring (issue 12), compared bit for bit after it.
//!
//! Each case runs the release binary as a user would and compares what it wrote with
//! `tests/golden/behaviour/CASE/`, except for wall-clock fields (seconds, rates), which are
//! removed from both sides by [`normalise`]. A change meant to alter numbers re-records the
//! files in its own commit: `DELAYRL_BLESS=1 cargo test --release --features atari --test behaviour`,
//! and says why in the message.
//!
//! The numbers are those of an x86-64 machine with AVX2 and FMA (the MLP's inference
//! kernel uses fused multiply-adds where the CPU has them), as CI's machines are.

use std::path::{Path, PathBuf};
use std::process::Command;

fn golden_dir(case: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/behaviour").join(case)
}

fn scratch(case: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("delayrl-behaviour-{}-{case}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the binary; panics with its stderr unless it succeeds. Returns stdout.
fn delayrl(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_delayrl")).args(args).output().unwrap();
    assert!(out.status.success(), "delayrl {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// Fields that measure time, not behaviour.
const CLOCK_KEYS: [&str; 6] =
    ["wall_s", "train_steps_per_sec", "decisions_per_sec", "steps_per_sec", "seconds", "secs"];

fn strip_json(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !CLOCK_KEYS.contains(&k.as_str()));
            m.values_mut().for_each(strip_json);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_json),
        _ => {}
    }
}

/// `text` with every wall-clock quantity removed, by file kind.
fn normalise(name: &str, text: &str) -> String {
    if name.ends_with(".json") {
        let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
        strip_json(&mut v);
        return serde_json::to_string_pretty(&v).unwrap() + "\n";
    }
    if name.ends_with(".csv") {
        // Parsed as CSV: an id holds commas inside its quotes, so splitting lines on commas
        // would shift every later column (and once cut the returns off the goldens).
        let mut reader = csv::ReaderBuilder::new().has_headers(false).from_reader(text.as_bytes());
        let records: Vec<csv::StringRecord> = reader.records().map(|r| r.unwrap()).collect();
        let Some(header) = records.first() else { return String::new() };
        let keep: Vec<usize> = (0..header.len()).filter(|&i| !CLOCK_KEYS.contains(&&header[i])).collect();
        let mut writer = csv::Writer::from_writer(vec![]);
        for r in &records {
            assert_eq!(r.len(), header.len(), "{name}: a row of {} cells under a header of {}", r.len(), header.len());
            writer.write_record(keep.iter().map(|&i| &r[i])).unwrap();
        }
        return String::from_utf8(writer.into_inner().unwrap()).unwrap();
    }
    // Reports and printed text: drop the lines that state times.
    text.lines()
        .filter(|l| {
            let l = l.to_lowercase();
            !(l.contains("wall time")
                || l.contains("cpu-s")
                || l.contains("projected")
                || l.contains("ms per")
                || l.starts_with("wrote "))
        })
        .map(|l| format!("{l}\n"))
        .collect()
}

/// Compares (or, with DELAYRL_BLESS=1, records) `files` of `dir` against the case's golden.
fn check(case: &str, dir: &Path, files: &[&str]) {
    let golden = golden_dir(case);
    let bless = std::env::var_os("DELAYRL_BLESS").is_some();
    for &f in files {
        let got = normalise(f, &std::fs::read_to_string(dir.join(f)).unwrap_or_else(|e| panic!("{case}/{f}: {e}")));
        let path = golden.join(f);
        if bless {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, &got).unwrap();
            continue;
        }
        let want = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("golden {}: {e}", path.display()));
        if got != want {
            let line = got.lines().zip(want.lines()).position(|(a, b)| a != b).unwrap_or(0);
            panic!(
                "{case}/{f} differs from its golden at line {}:\n  got  {}\n  want {}",
                line + 1,
                got.lines().nth(line).unwrap_or("<end>"),
                want.lines().nth(line).unwrap_or("<end>")
            );
        }
    }
}

fn check_stdout(case: &str, name: &str, stdout: &str) {
    let dir = scratch(&format!("{case}-stdout"));
    std::fs::write(dir.join(name), stdout).unwrap();
    check(case, &dir, &[name]);
    std::fs::remove_dir_all(&dir).unwrap();
}

const TRAIN_FLAGS: [&str; 14] = [
    "--delay",
    "2",
    "--seed",
    "3",
    "--steps",
    "400",
    "--set",
    "eval_every=200",
    "--set",
    "eval_steps=100",
    "--set",
    "final_eval_steps=200",
    "--set",
    "ddqn.learning_starts=100",
];

fn train_case(env: &str, method: &str) {
    let case = format!("train-{env}-{method}");
    let dir = scratch(&case);
    let out = dir.join("run");
    let out_s = out.to_str().unwrap();
    let mut args = vec!["train", "--env", env, "--method", method, "--set", "smbs.m=8", "--out", out_s];
    args.extend(TRAIN_FLAGS);
    delayrl(&args);
    check(&case, &out, &["summary.json", "curve.csv"]);
    let eval = delayrl(&["eval", out_s, "--steps", "150"]);
    check_stdout(&case, "eval.txt", &eval);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn train_every_method_on_frozen_lake() {
    for method in ["smbs", "delayed-q", "amdp", "exact-belief", "oblivious", "optimal-amdp", "random"] {
        train_case("frozen-lake", method);
    }
}

#[test]
fn train_every_method_on_cartpole() {
    for method in ["smbs", "delayed-q", "amdp", "oblivious", "random"] {
        train_case("cartpole", method);
    }
}

#[test]
fn train_q_on_cartpole() {
    let case = "train-q-cartpole";
    let dir = scratch(case);
    let out = dir.join("q");
    let out_s = out.to_str().unwrap();
    let args = ["train-q", "--env", "cartpole", "--steps", "1500", "--eval-every", "500", "--eval-episodes", "3"];
    delayrl(&[&args[..], &["--seed", "4", "--out", out_s]].concat());
    check(case, &out, &["summary.json", "curve.csv", "config.toml"]);
    check_stdout(case, "eval-q.txt", &delayrl(&["eval-q", out_s, "--episodes", "4"]));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reproduce_tiny() {
    let case = "reproduce-tiny";
    let dir = scratch(case);
    let stdout = delayrl(&["reproduce", "--scale", "tiny", "--jobs", "2", "--out", dir.to_str().unwrap()]);
    let files = [
        "runs.csv",
        "report.md",
        "results/runs.csv",
        "optimum-gap/runs.csv",
        "q-robustness/seed0.json",
        "q-robustness/seed1.json",
        "cliff/episodes.csv",
        "results/runs/env=stormy-road,delay=5,method=smbs,r=0.05,seed=1/curve.csv",
        "figures/results.svg",
        "figures/q_robustness.svg",
        "figures/q_robustness_returns.svg",
        "figures/cliff_paths.svg",
        "figures/cliff_risk.svg",
        "figures/optimum_gap.svg",
    ];
    check(case, &dir, &files);
    check_stdout(case, "stdout.txt", &stdout);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn demo_and_rollout() {
    check_stdout("demo", "demo.txt", &delayrl(&["demo", "--episodes", "3", "--delay", "3"]));
    let rollout = delayrl(&["rollout", "--env", "puddle-world", "--delay", "4", "--episodes", "3", "--seed", "9"]);
    check_stdout("demo", "rollout.txt", &rollout);
}

#[cfg(feature = "atari")]
#[test]
fn reproduce_atari_tiny() {
    let case = "atari-tiny";
    let dir = scratch(case);
    let stdout =
        delayrl(&["reproduce", "--only", "atari", "--scale", "tiny", "--jobs", "2", "--out", dir.to_str().unwrap()]);
    // Every file the golden holds must be written again (a blessing records what was written).
    let listed =
        if std::env::var_os("DELAYRL_BLESS").is_some() { dir.join("atari") } else { golden_dir(case).join("atari") };
    let root = listed.parent().unwrap().to_path_buf();
    let mut files: Vec<String> = walk(&listed)
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .map(|p| p.strip_prefix(&root).unwrap().to_str().unwrap().to_string())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "the Atari reproduction wrote no summaries");
    files.extend(["runs.csv".to_string(), "report.md".to_string()]);
    let files: Vec<&str> = files.iter().map(String::as_str).collect();
    check(case, &dir, &files);
    check_stdout(case, "stdout.txt", &stdout);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[cfg(feature = "atari")]
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = vec![];
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() { out.extend(walk(&p)) } else { out.push(p) }
    }
    out
}
