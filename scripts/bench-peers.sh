#!/usr/bin/env bash
# delayrl against the tools users would otherwise pick, measured in this run on this
# machine, one thread each. The peers install into a virtualenv of their own (never a test
# dependency); their scripts come from ../shared/peers (or $PEERS_DIR).
#   scripts/bench-peers.sh [env|dqn|smbs|ale|python|all] [STEPS]
# SMBS_ROUNDS and ALE_ROUNDS (default 3) set how many turns the SMBS and Freeway peers
# take; their verdicts are the median round's ratios.
set -euo pipefail
cd "$(dirname "$0")/.."
what=${1:-env}
steps=${2:-200000}
peers=${PEERS_DIR:-../shared/peers}
venv=.venv-peers
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
pkgs="gymnasium==1.4.0 numpy"
case "$what" in dqn|smbs|all) pkgs="$pkgs torch stable-baselines3" ;; esac
case "$what" in ale|all) pkgs="$pkgs ale-py==0.12.1" ;; esac
"$venv/bin/pip" install -q $pkgs
cargo build --release -q
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 RAYON_NUM_THREADS=1
bin=./target/release/delayrl
ratio() { python3 -c "import sys; a, b = float(sys.argv[1]), float(sys.argv[2]); print(f'{a:,.0f} vs {b:,.0f} -> {a / b:.2f}x')" "$1" "$2"; }
# The mean of two rates (delayrl right before and right after its peer), and a's over b.
mean2() { python3 -c "import sys; print((float(sys.argv[1]) + float(sys.argv[2])) / 2)" "$1" "$2"; }
quotient() { python3 -c "import sys; print(float(sys.argv[1]) / float(sys.argv[2]))" "$1" "$2"; }
# "LABEL: median ratio Mx over N rounds (r1x, ...)" from the rounds' ratios.
median_line() {
  python3 -c "import statistics, sys; r = [float(x) for x in sys.argv[2:]]; print(f'{sys.argv[1]}: median ratio {statistics.median(r):.2f}x over {len(r)} rounds (' + ', '.join(f'{x:.2f}x' for x in r) + ')')" "$@"
}

if [ "$what" = env ] || [ "$what" = all ]; then
  gym_out=$("$venv/bin/python" "$peers/bench_env.py" "$steps")
  ours=$($bin bench-envs --steps "$steps")
  echo "$gym_out"; echo "$ours"
  echo "cartpole steps/s:    delayrl $(ratio "$(echo "$ours" | awk '$1=="cartpole"{print $2}')" "$(echo "$gym_out" | sed -n 's/^CartPole-v1:.*median=\([0-9]*\).*/\1/p')") (Gymnasium)"
  echo "frozen-lake steps/s: delayrl $(ratio "$(echo "$ours" | awk '$1=="frozen-lake"{print $2}')" "$(echo "$gym_out" | sed -n 's/^FrozenLake.*median=\([0-9]*\).*/\1/p')") (Gymnasium)"
fi

if [ "$what" = dqn ] || [ "$what" = all ]; then
  sb3_out=$("$venv/bin/python" "$peers/bench_dqn.py" 1 0 1 2)
  echo "$sb3_out"
  rates=()
  for seed in 0 1 2; do
    dir=$(mktemp -d)
    rmdir "$dir"
    $bin train-q --env cartpole --r 0 --steps 20000 --seed $seed --eval-every 20000 --eval-episodes 20 --out "$dir" > /dev/null
    rates+=("$(python3 -c "import json; print(json.load(open('$dir/summary.json'))['train_steps_per_sec'])")")
    rm -rf "$dir"
  done
  ours=$(python3 -c "import statistics, sys; print(statistics.median(map(float, sys.argv[1:])))" "${rates[@]}")
  echo "delayrl train-q (same settings: 20k steps, batch 64, train_freq 1, 2x64, learning_starts 1000): ${rates[*]} env steps/s"
  echo "DQN env steps/s:     delayrl $(ratio "$ours" "$(echo "$sb3_out" | sed -n 's/.*median env_steps\/s=\([0-9]*\).*/\1/p')") (SB3)"
fi

if [ "$what" = smbs ] || [ "$what" = all ]; then
  # This machine's speed drifts by up to 1.6x over minutes, so delayrl is measured right
  # before and right after each peer, and a ratio uses the mean of the two. One such
  # ratio still swung from 4.4x to 5.9x between runs minutes apart, so the peers take
  # SMBS_ROUNDS turns (default 3) and the verdict is the median round's ratio.
  rounds=${SMBS_ROUNDS:-3}
  smbs_ours() { $bin bench-smbs --m 50 --alpha 1.0 --delays 5,25; }
  rate_at() { echo "$1" | sed -n "s/.*d= *$2 M=50: *\([0-9]*\) decisions.*/\1/p"; }
  declare -A ratios
  before=$(smbs_ours)
  echo "$before"
  for round in $(seq 1 "$rounds"); do
    for backend in numpy torch; do
      peer=$("$venv/bin/python" "$peers/bench_smbs.py" "$backend" 1)
      echo "$peer"
      after=$(smbs_ours)
      echo "$after"
      for d in 5 25; do
        theirs=$(echo "$peer" | sed -n "s/.*d= *$d M=50: wall decisions\/s median= *\([0-9]*\).*/\1/p")
        b=$(rate_at "$before" "$d") a=$(rate_at "$after" "$d")
        mine=$(mean2 "$b" "$a")
        echo "SMBS d=$d decisions/s, round $round: delayrl $(ratio "$mine" "$theirs") ($backend; delayrl $b before, $a after)"
        ratios[$backend,$d]+="$(quotient "$mine" "$theirs") "
      done
      before=$after
    done
  done
  for backend in numpy torch; do
    for d in 5 25; do
      # shellcheck disable=SC2086
      median_line "SMBS d=$d decisions/s against $backend" ${ratios[$backend,$d]}
    done
  done
fi

if [ "$what" = ale ] || [ "$what" = all ]; then
  # delayrl right before and right after the peer, as for SMBS: the machine drifts. The
  # peer takes ALE_ROUNDS turns (default 3) and the verdict is the median round's ratio.
  rounds=${ALE_ROUNDS:-3}
  ale_ours() { bash scripts/atari.sh bench-atari --game freeway --frames 80000 --frames-only; }
  ale_rate() { echo "$1" | sed -n 's/.*; \([0-9]*\) agent steps\/s).*/\1/p'; }
  ale_ratios=()
  before=$(ale_ours)
  echo "$before"
  for round in $(seq 1 "$rounds"); do
    peer=$("$venv/bin/python" "$peers/bench_ale.py" 20000)
    echo "$peer"
    after=$(ale_ours)
    echo "$after"
    theirs=$(echo "$peer" | sed -n 's/.*obs_type=grayscale.*median=\([0-9]*\) agent-steps.*/\1/p')
    b=$(ale_rate "$before") a=$(ale_rate "$after")
    mine=$(mean2 "$b" "$a")
    echo "Freeway agent steps/s, round $round (frameskip 4, sticky; ours also max-pools, resizes to 84x84, stacks 4 and delays by 5): delayrl $(ratio "$mine" "$theirs") (ale-py grayscale; delayrl $b before, $a after)"
    ale_ratios+=("$(quotient "$mine" "$theirs")")
    before=$after
  done
  median_line "Freeway agent steps/s against ale-py" "${ale_ratios[@]}"
fi

if [ "$what" = python ] || [ "$what" = all ]; then
  # Our wheel into the peers' virtualenv, beside Gymnasium 1.4.
  "$venv/bin/pip" install -q maturin
  rm -rf target/pywheel-bench
  (cd python && "../$venv/bin/maturin" build --release --quiet --out ../target/pywheel-bench)
  "$venv/bin/pip" install -q --no-deps --force-reinstall target/pywheel-bench/delayrl-*.whl
  "$venv/bin/python" scripts/bench_python.py "$steps"
fi
