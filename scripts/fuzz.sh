#!/usr/bin/env bash
# A long fuzz run of the inputs a user types: arbitrary --set overrides, raw --set text and
# grid files (tests/fuzz.rs), many more cases than the suite's 1,500 per property.
#   bash scripts/fuzz.sh [CASES]      (default 200000 per property; the command-line property
#   spawns the binary, so it runs CASES / 20 of those)
# Any panic fails the run and proptest prints the minimal failing input.
set -euo pipefail
cd "$(dirname "$0")/.."
cases="${1:-200000}"
echo "fuzz: $cases cases per property"
time PROPTEST_CASES="$cases" cargo test --release --test fuzz -- --test-threads 2
