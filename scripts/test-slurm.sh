#!/usr/bin/env bash
# The Slurm integration test: a real one-node Slurm (scripts/slurm-local.sh) runs a small
# grid as a job array; its runs.csv must equal a local sweep's byte for byte, also after an
# array is cancelled midway and only the missing runs are resubmitted.
#
#   bash scripts/test-slurm.sh
#
# Needs root to start Slurm; without it the test says so and is skipped (exit 0). Uses the
# release binary that `cargo test --release` built (built here when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "$(id -u)" != 0 ]; then
    echo "test-slurm: SKIPPED: starting Slurm needs root"
    exit 0
fi
[ -x target/release/delayrl ] || cargo build --release --quiet --bin delayrl
bin=$PWD/target/release/delayrl
work=$(mktemp -d /tmp/delayrl-slurm-test.XXXXXX)
bash scripts/slurm-local.sh start
trap 'scancel --quiet --user="$(id -un)" 2>/dev/null || true; bash scripts/slurm-local.sh stop >/dev/null; rm -rf "$work"' EXIT

fail() { echo "test-slurm: FAILED: $*" >&2; exit 1; }
trap 'echo "test-slurm: FAILED: line $LINENO: $BASH_COMMAND" >&2' ERR
# Waits (bounded, polling squeue) until job $1 has left the queue.
wait_job() {
    for _ in $(seq 1200); do
        [ -z "$(squeue -h -j "$1" 2>/dev/null)" ] && return 0
        sleep 0.25
    done
    fail "job $1 still queued after 300 s"
}
job_of() { sed -n 's/^submitted job \([0-9]*\):.*/\1/p' <<<"$1"; }

cat >"$work/grid.toml" <<'GRID'
[base]
env = "stormy-road"
steps = 8000
eval_every = 2000
eval_steps = 400
final_eval_steps = 800
[grid]
delay = [1, 3]
method = ["smbs", "delayed-q", "amdp"]
GRID

echo "test-slurm: local reference sweep"
"$bin" sweep "$work/grid.toml" --out "$work/local" --jobs 2 >/dev/null

echo "test-slurm: 1. the grid as an array of 6 tasks"
out=$("$bin" sweep "$work/grid.toml" --out "$work/a" --slurm --slurm-opt "--time=00:10:00")
echo "  $out"
job=$(job_of "$out")
[ -n "$job" ] || fail "no job id in: $out"
grep -q -- '--time=00:10:00' "$work/a/slurm/sweep.sbatch" || fail "the --slurm-opt did not reach the script"
collect_job=$(sed -n 's/.*; job \([0-9]*\) writes runs.csv after it;.*/\1/p' <<<"$out")
[ -n "$collect_job" ] || fail "no dependent collect job in: $out"
wait_job "$job"
wait_job "$collect_job"
# The dependent job wrote the CSVs by itself.
cmp "$work/local/runs.csv" "$work/a/runs.csv" || fail "the collect job's runs.csv differs from the local sweep's"
"$bin" sweep "$work/grid.toml" --out "$work/a" --collect >/dev/null || fail "collect reports missing runs"
cmp "$work/local/runs.csv" "$work/a/runs.csv" || fail "runs.csv differs from the local sweep's"
cmp "$work/local/settings.csv" "$work/a/settings.csv" || fail "settings.csv differs from the local sweep's"
out=$("$bin" sweep "$work/grid.toml" --out "$work/a" --slurm)
[[ "$out" == "all 6 runs are finished: nothing to submit" ]] || fail "resubmitting a finished array did something: $out"

echo "test-slurm: 2. an array of 3 tasks (2 runs each), cancelled midway, then --only-missing"
out=$("$bin" sweep "$work/grid.toml" --out "$work/b" --slurm --runs-per-task 2)
job=$(job_of "$out")
for _ in $(seq 1200); do
    n=$( (find "$work/b/runs" -name summary.json 2>/dev/null || true) | wc -l)
    [ "$n" -ge 1 ] && break
    sleep 0.25
done
scancel "$job"
wait_job "$job"
done_before=$(find "$work/b/runs" -name summary.json | wc -l)
[ "$done_before" -lt 6 ] || fail "the array finished before it could be cancelled; make the runs longer"
rc=0
collected=$("$bin" sweep "$work/grid.toml" --out "$work/b" --collect) || rc=$?
[ "$rc" = 1 ] || fail "collect of an incomplete sweep exited $rc, not 1"
grep -q '^missing: ' <<<"$collected" || fail "collect did not list the missing runs: $collected"
resubmit=$(sed -n 's/^resubmit them with: delayrl //p' <<<"$collected")
grep -q -- '--only-missing --runs-per-task 2' <<<"$resubmit" || fail "unexpected resubmit command: $resubmit"
echo "  $done_before of 6 finished before scancel; resubmitting: delayrl $resubmit"
# The finished runs must be skipped, not redone: their summaries stay the same files
# (a rewrite is atomic, through a new inode).
before=$(find "$work/b/runs" -name summary.json -exec stat -c '%n %i %Y' {} + | sort)
out=$(eval "\"$bin\" $resubmit")
echo "  $out"
job=$(job_of "$out")
wait_job "$job"
"$bin" sweep "$work/grid.toml" --out "$work/b" --collect >/dev/null || fail "runs still missing after --only-missing"
while read -r name inode mtime; do
    [ "$(stat -c '%i %Y' "$name")" = "$inode $mtime" ] || fail "$name was rewritten by the resubmission"
done <<<"$before"
grep -h "^task " "$work/b/slurm/logs/${job}_"*.out | grep -q "cached [1-9]" || fail "no task of the resubmission reports a cached run"
cmp "$work/local/runs.csv" "$work/b/runs.csv" || fail "runs.csv after the resubmission differs from the local sweep's"

echo "test-slurm: 3. a local sweep is refused while an array task holds the directory"
out=$("$bin" sweep "$work/grid.toml" --out "$work/c" --slurm --set steps=20000 --slurm-opt "--time=00:10:00")
job=$(job_of "$out")
# A task holds the lock once it trains: its first run directory has a config.
for _ in $(seq 1200); do
    compgen -G "$work/c/runs/*/config.toml" >/dev/null && break
    sleep 0.25
done
rc=0
msg=$("$bin" sweep "$work/grid.toml" --out "$work/c" --set steps=20000 2>&1) || rc=$?
scancel "$job"
wait_job "$job"
[ "$rc" = 1 ] && grep -q "is in use by process" <<<"$msg" || fail "a local sweep ran beside the array (exit $rc): $msg"

echo "test-slurm: 4. reproduce --scale tiny --slurm against a local reproduction"
"$bin" reproduce --scale tiny --out "$work/repro-local" >/dev/null 2>&1
out=$("$bin" reproduce --scale tiny --out "$work/repro" --slurm --slurm-opt "--time=00:20:00")
echo "$out" | sed 's/^/  /'
final=$(sed -n 's/^reproduction: job \([0-9]*\) after them.*/\1/p' <<<"$out")
[ -n "$final" ] || fail "no final reproduction job in: $out"
wait_job "$final"
cmp "$work/repro-local/runs.csv" "$work/repro/runs.csv" || fail "the Slurm reproduction's runs.csv differs from the local one's"
# The final job trained none of the arrays' runs again.
log=$(cat "$work/repro/slurm/logs/reproduce_$final.out")
for exp in results return-scale amdp-tuning optimum-gap delay-robustness; do
    grep -q "$work/repro/$exp: [0-9]* runs cached, 0 new to run" <<<"$log" ||
        fail "the final job did not find $exp's runs cached: $log"
done
[ -s "$work/repro/report.md" ] || fail "no report.md"

if "$bin" envs | grep -q "feature \`atari\`, built in"; then
    echo "test-slurm: 5. reproduce --scale tiny --only atari --slurm (its network and evaluation arrays) against a local one"
    "$bin" reproduce --scale tiny --only atari --out "$work/atari-local" >/dev/null 2>&1
    out=$("$bin" reproduce --scale tiny --only atari --out "$work/atari" --slurm --slurm-opt "--time=00:20:00")
    echo "$out" | sed 's/^/  /'
    grep -q "^atari-eval: job [0-9]*, 6 array tasks" <<<"$out" || fail "no evaluation array: $out"
    final=$(sed -n 's/^reproduction: job \([0-9]*\) after them.*/\1/p' <<<"$out")
    wait_job "$final"
    cmp "$work/atari-local/runs.csv" "$work/atari/runs.csv" || fail "the Slurm Atari runs.csv differs from the local one's"
    [ "$(cat "$work/atari/atari/slurm/logs/"*.out | grep -c ': done$')" = 9 ] || fail "not every Atari item ran as its own task"
else
    echo "test-slurm: 5. SKIPPED: this binary has no Atari (the README's test command builds it with --features atari)"
fi

echo "test-slurm: passed"
