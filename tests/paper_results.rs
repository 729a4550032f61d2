//! The committed paper-scale reference run (`docs/results/paper/`): its report states the
//! verdicts that the declared rules give on its committed `runs.csv`, so neither can be
//! edited by hand without this test failing.

use std::path::Path;

use delayrl::experiment::{Verdict, claims, read_rows};

#[test]
fn the_committed_paper_report_states_the_verdicts_its_runs_give() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/results/paper");
    let rows = read_rows(&dir.join("runs.csv")).unwrap();
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(report.contains("**Scale**: Paper."), "the committed report is not at paper scale");
    let found: Vec<_> = claims(&rows).into_iter().filter(|c| c.was_run(&rows)).collect();
    assert!(found.len() >= 15, "only {} claims were run", found.len());
    for c in &found {
        let line = format!("| {} | {} | **{}** |", c.text, c.source, c.verdict);
        assert!(report.contains(&line), "the report does not state: {line}");
    }
    let held = found.iter().filter(|c| c.verdict == Verdict::Holds).count();
    let failed = found.iter().filter(|c| c.verdict == Verdict::DoesNotHold).count();
    let tally = format!(
        "{held} of {} claims hold, {failed} do not, {} are inconclusive at this scale.",
        found.len(),
        found.len() - held - failed
    );
    assert!(report.contains(&tally), "the report's tally is not: {tally}");
}

/// The end-to-end wall time the committed report states is the one its ledger recorded
/// for an invocation that started in an empty directory and finished.
#[test]
fn the_committed_paper_report_states_the_wall_time_its_ledger_recorded() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/results/paper");
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    let ledger = std::fs::read_to_string(dir.join("invocations.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(ledger.lines().next().unwrap()).unwrap();
    assert_eq!(first["fresh"], true, "the first invocation did not start in an empty directory");
    assert!(first["command"].as_str().unwrap().starts_with("delayrl reproduce --scale paper"));
    let took = format!("started in an empty directory and took {:.0} s", first["wall_s"].as_f64().unwrap());
    assert!(report.contains(&took), "the report does not state: {took}");
}
