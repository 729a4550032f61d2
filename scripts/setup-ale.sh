#!/usr/bin/env bash
# Prepares the Arcade Learning Environment for the `atari` cargo feature, idempotently.
#
# Everything comes from registries at set-up time: cmake and zlib from Debian, the C++
# source and the ROMs from the ale-py source package on PyPI. Nothing is committed.
# The result is cached in $DELAYRL_ALE_DIR (default ~/.cache/delayrl/ale-0.12.1) and a
# second run returns at once. build.rs reads the same directory.
#
# ALE is built as RelWithDebInfo with -O3: the Release build turns on LTO, whose objects
# Rust's linker cannot read. No Python bindings, no SDL.
set -euo pipefail

version=0.12.1
dir="${DELAYRL_ALE_DIR:-${HOME:-/root}/.cache/delayrl/ale-$version}"
stamp="$dir/.complete"
if [[ -f "$stamp" ]]; then
    exit 0
fi

need=()
command -v cmake >/dev/null || need+=(cmake)
command -v g++ >/dev/null || need+=(g++)
[[ -f /usr/include/zlib.h ]] || need+=(zlib1g-dev)
if ((${#need[@]})); then
    echo "setup-ale: installing ${need[*]} from Debian" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
fi

rm -rf "$dir"
mkdir -p "$dir"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

echo "setup-ale: fetching the ale-py $version source package from PyPI" >&2
python3 -m pip download --quiet --no-deps --no-binary ale-py --no-build-isolation \
    "ale-py==$version" -d "$work" 2>/dev/null \
  || python3 -m pip download --quiet --no-deps --no-binary ale-py "ale-py==$version" -d "$work"
tar -xzf "$work/ale_py-$version.tar.gz" -C "$work"
src="$work/ale_py-$version"

echo "setup-ale: building ALE (RelWithDebInfo, -O3); a few minutes on 2 cores" >&2
cmake -S "$src" -B "$work/build" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O3 -g0 -DNDEBUG" \
    -DBUILD_PYTHON_LIB=OFF -DBUILD_CPP_LIB=ON -DSDL_SUPPORT=OFF -DBUILD_VECTOR_LIB=OFF \
    -DCMAKE_POSITION_INDEPENDENT_CODE=ON -DCMAKE_INSTALL_PREFIX="$dir" >"$work/cmake.log" 2>&1 \
  || { cat "$work/cmake.log" >&2; exit 1; }
cmake --build "$work/build" -j "$(nproc)" >"$work/build.log" 2>&1 || { tail -50 "$work/build.log" >&2; exit 1; }
cmake --install "$work/build" >/dev/null

mkdir -p "$dir/roms"
cp "$src"/src/ale/python/roms/*.bin "$dir/roms/"
cp "$src/LICENSE.md" "$dir/LICENSE.md"
touch "$stamp"
echo "setup-ale: ALE $version ready in $dir" >&2
