#!/usr/bin/env bash
# Builds the Python wheel into a virtualenv of its own and runs the pytest suite.
#
#   bash scripts/test-python.sh [PYTEST ARGS]
#
# The virtualenv (target/pyenv) gets maturin, gymnasium, numpy and pytest from PyPI on
# its first run; later runs reuse it. The wheel is the same abi3 wheel `pip install
# ./python` builds. The tests compare messages and run directories with the CLI, which
# `cargo test --release` has already built; without it those comparisons are skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/pyenv
if [ ! -x "$venv/bin/pytest" ] || [ ! -x "$venv/bin/maturin" ]; then
    echo "test-python: creating $venv (maturin, gymnasium, numpy, pytest from PyPI)"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --upgrade pip
    "$venv/bin/pip" install --quiet "maturin>=1.9,<2" "gymnasium>=1.0,<2" "numpy>=1.21" "pytest>=7"
fi
[ -x target/release/delayrl ] || echo "test-python: target/release/delayrl is not built; the CLI comparisons will be skipped"
# With ALE prepared (scripts/setup-ale.sh, which the README's test command runs first),
# the wheel carries the Atari games and their tests run too.
features=()
ale="${DELAYRL_ALE_DIR:-${HOME:-/root}/.cache/delayrl/ale-0.12.1}"
if [ -d "$ale/lib" ] && [ -d "$ale/roms" ]; then
    features=(--features atari)
else
    echo "test-python: ALE is not prepared (bash scripts/setup-ale.sh); building without Atari"
fi
out=target/pywheel
rm -rf "$out"
(cd python && "../$venv/bin/maturin" build --release --quiet "${features[@]}" --out "../$out")
"$venv/bin/pip" install --quiet --no-deps --force-reinstall "$out"/delayrl-*.whl
# From the repository root, so that `python/delayrl` (without its compiled core) is not
# on the path ahead of the installed wheel.
DELAYRL_BIN="$PWD/target/release/delayrl" "$venv/bin/pytest" -q python/tests "$@"
