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
#
# The build is profile-guided (docs/design.md §5.53): an instrumented build first plays the
# paper's seven games for a while (csrc/ale_profile.cpp), and gcc then builds ALE again
# from that profile. The emulator is most of an Atari step, and this made it about a tenth
# faster here. The emulation's results do not change (the same C++, only laid out anew).
# DELAYRL_ALE_PGO=0 builds once, without a profile, for a quicker set-up.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
version=0.12.1
dir="${DELAYRL_ALE_DIR:-${HOME:-/root}/.cache/delayrl/ale-$version}"
stamp="$dir/.complete"
pgo="${DELAYRL_ALE_PGO:-1}"
[[ "$pgo" == 0 || "$pgo" == 1 ]] || { echo "setup-ale: DELAYRL_ALE_PGO must be 0 or 1, not '$pgo'" >&2; exit 2; }
# The stamp names the recipe that made the cache, so a cache from another recipe (an older
# script, the other DELAYRL_ALE_PGO, or another profile run) is rebuilt instead of reused.
recipe="ale-$version o3 pgo=$pgo recipe=2"
if [[ "$pgo" == 1 ]]; then
    recipe+=" profile=$(sha256sum "$here/../csrc/ale_profile.cpp" | cut -c1-16)"
fi
if [[ -f "$stamp" && "$(cat "$stamp")" == "$recipe" ]]; then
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

# One configure and build of ALE with extra compiler flags, installed into $2.
build() {
    local flags=$1 prefix=$2
    cmake -S "$src" -B "$work/build" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
        -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O3 -g0 -DNDEBUG $flags" \
        -DBUILD_PYTHON_LIB=OFF -DBUILD_CPP_LIB=ON -DSDL_SUPPORT=OFF -DBUILD_VECTOR_LIB=OFF \
        -DCMAKE_POSITION_INDEPENDENT_CODE=ON -DCMAKE_INSTALL_PREFIX="$prefix" >"$work/cmake.log" 2>&1 \
      || { cat "$work/cmake.log" >&2; exit 1; }
    cmake --build "$work/build" -j "$(nproc)" >"$work/build.log" 2>&1 || { tail -50 "$work/build.log" >&2; exit 1; }
    cmake --install "$work/build" >/dev/null
}

roms="$src/src/ale/python/roms"
if [[ "$pgo" == 1 ]]; then
    # The profile's paths name the build's object files, so both builds share $work/build.
    prof="$work/profile"
    echo "setup-ale: building ALE instrumented for its profile (1 of 2); a few minutes on 2 cores" >&2
    build "-fprofile-generate -fprofile-update=single -fprofile-dir=$prof" "$work/instrumented"
    fail="DELAYRL_ALE_PGO=0 bash scripts/setup-ale.sh builds ALE once, without a profile"
    g++ -O2 -std=c++17 -fprofile-generate -fprofile-dir="$prof" -I "$work/instrumented/include" \
        "$here/../csrc/ale_profile.cpp" "$work/instrumented/lib/libale.a" -lz -o "$work/ale_profile" \
      || { echo "setup-ale: building the profile run (csrc/ale_profile.cpp) failed; $fail" >&2; exit 1; }
    echo "setup-ale: profiling the emulator on the paper's seven games (about a minute)" >&2
    games=(freeway ms_pacman name_this_game qbert road_runner star_gunner time_pilot)
    "$work/ale_profile" 15000 $(printf "$roms/%s.bin " "${games[@]}") \
      || { echo "setup-ale: the profile run failed; $fail" >&2; exit 1; }
    echo "setup-ale: building ALE from the profile (2 of 2)" >&2
    build "-fprofile-use -fprofile-partial-training -fprofile-dir=$prof -Wno-missing-profile" "$dir"
else
    echo "setup-ale: building ALE (RelWithDebInfo, -O3); a few minutes on 2 cores" >&2
    build "" "$dir"
fi

mkdir -p "$dir/roms"
cp "$roms"/*.bin "$dir/roms/"
cp "$src/LICENSE.md" "$dir/LICENSE.md"
echo "$recipe" > "$stamp"
echo "setup-ale: ALE $version ready in $dir" >&2
