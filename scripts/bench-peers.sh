#!/usr/bin/env bash
# Environment throughput against Gymnasium, both measured in this run on this machine.
# Installs the peers into a virtualenv of its own (never a test dependency).
#   scripts/bench-peers.sh [STEPS]
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-200000}
peers=${PEERS_DIR:-../shared/peers}
venv=.venv-peers
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q gymnasium==1.4.0 numpy
cargo build --release -q
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 RAYON_NUM_THREADS=1
gym_out=$("$venv/bin/python" "$peers/bench_env.py" "$steps")
ours=$(./target/release/delayrl bench-envs --steps "$steps")
echo "$gym_out"
echo "$ours"
gym_cp=$(echo "$gym_out" | sed -n 's/^CartPole-v1:.*median=\([0-9]*\).*/\1/p')
gym_fl=$(echo "$gym_out" | sed -n 's/^FrozenLake.*median=\([0-9]*\).*/\1/p')
our_cp=$(echo "$ours" | awk '$1=="cartpole"{print $2}')
our_fl=$(echo "$ours" | awk '$1=="frozen-lake"{print $2}')
python3 - "$gym_cp" "$our_cp" "$gym_fl" "$our_fl" <<'PY'
import sys
g_cp, o_cp, g_fl, o_fl = map(float, sys.argv[1:])
print(f"cartpole:    delayrl {o_cp:,.0f} vs gymnasium {g_cp:,.0f} steps/s -> {o_cp / g_cp:.1f}x")
print(f"frozen-lake: delayrl {o_fl:,.0f} vs gymnasium {g_fl:,.0f} steps/s -> {o_fl / g_fl:.1f}x")
PY
