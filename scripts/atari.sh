#!/usr/bin/env bash
# Runs delayrl with Atari: sets ALE up (idempotent, cached), builds with --features atari,
# then passes every argument to the binary, e.g.
#   bash scripts/atari.sh reproduce --only atari            # quick scale
#   bash scripts/atari.sh reproduce --only atari --scale paper
#   bash scripts/atari.sh bench-atari
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-ale.sh
cargo build --release --quiet --features atari
exec ./target/release/delayrl "$@"
