#!/usr/bin/env bash
# Undelayed Double DQN on CartPole (r = 0), 1e5 steps, seeds 0-4, two at a time.
# Prints each seed's best greedy mean return over 20 episodes and its wall time.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q
out=${1:-/tmp/delayrl-cartpole-q}
rm -rf "$out" && mkdir -p "$out"
seq 0 4 | xargs -P 2 -I{} sh -c "./target/release/delayrl train-q --env cartpole --r 0 --steps 100000 --seed {} --out $out/seed{} > $out/seed{}.log 2>&1"
printf "%-5s %12s %10s %10s %9s\n" seed best_return at_step steps/s wall_s
for s in 0 1 2 3 4; do
  python3 -c "import json,sys; d=json.load(open('$out/seed$s/summary.json')); print(f\"{$s:<5} {d['best']['mean_return']:>12.1f} {d['best']['step']:>10} {d['steps_per_sec']:>10.0f} {d['wall_s']:>9.1f}\")"
done
