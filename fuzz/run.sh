#!/usr/bin/env bash
# Builds every fuzz target once, then runs each on its committed seed corpus
# for SECONDS_PER_TARGET seconds (default 10), one after the other.
#
#   fuzz/run.sh [SECONDS_PER_TARGET] [TARGET...]
#
# New corpus entries and any crash go to a scratch directory
# ($RETROLOC_FUZZ_OUT, default a fresh mktemp -d), never into fuzz/corpus.
# One line per target: name, executions, coverage, result. Exits 1 if a
# target crashed, timed out, ran out of memory or leaked (the line names the
# input that did it), or if the build failed.
#
# Without cargo-fuzz it prints "fuzz: skipped: ..." and exits 0, or 1 when
# RETROLOC_REQUIRE_FUZZ=1. Uses `cargo +nightly fuzz`, else
# `RUSTC_BOOTSTRAP=1 cargo fuzz` when no nightly toolchain is installed.
# The build is cargo-fuzz's default: optimized, with debug assertions and
# overflow checks, AddressSanitizer. CARGO_BUILD_JOBS is honoured (set it to
# 1 on a shared machine); RETROLOC_FUZZ_BUILD_FLAGS adds `cargo fuzz build`
# flags.
set -euo pipefail

secs=${1:-10}
if ! [[ $secs =~ ^[0-9]+$ ]] || [ "$secs" -lt 1 ]; then
    echo "usage: fuzz/run.sh [SECONDS_PER_TARGET] [TARGET...]" >&2
    exit 2
fi
shift $(($# > 0 ? 1 : 0))

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
cd "$here"

if ! command -v cargo-fuzz >/dev/null 2>&1 && ! cargo fuzz --version >/dev/null 2>&1; then
    echo "fuzz: skipped: cargo-fuzz not installed (cargo install cargo-fuzz)"
    if [ "${RETROLOC_REQUIRE_FUZZ:-0}" = 1 ]; then
        exit 1
    fi
    exit 0
fi

if cargo +nightly --version >/dev/null 2>&1; then
    fuzz=(cargo +nightly fuzz)
    rustc=(rustc +nightly)
else
    fuzz=(env RUSTC_BOOTSTRAP=1 cargo fuzz)
    rustc=(rustc)
fi
triple=$("${rustc[@]}" -vV | sed -n 's/^host: //p')

if [ $# -gt 0 ]; then
    targets=("$@")
else
    mapfile -t targets < <("${fuzz[@]}" list)
fi

# The dictionary of each target (none: no -dict).
dict_of() {
    case $1 in
        map | outline | camera_json | session_message | http_body) echo dict/json.dict ;;
        camera_yaml) echo dict/yaml.dict ;;
        frame_file | pair_message) echo dict/image.dict ;;
        *) echo "" ;;
    esac
}

out=${RETROLOC_FUZZ_OUT:-$(mktemp -d "${TMPDIR:-/tmp}/retroloc-fuzz.XXXXXX")}
mkdir -p "$out"

echo "fuzz: building the fuzz targets (${fuzz[*]} build, $triple)"
start=$(date +%s)
# shellcheck disable=SC2086 # RETROLOC_FUZZ_BUILD_FLAGS is a list of flags
if ! "${fuzz[@]}" build ${RETROLOC_FUZZ_BUILD_FLAGS:-} --target "$triple" >"$out/build.log" 2>&1; then
    tail -40 "$out/build.log" >&2
    echo "fuzz: FAILED: the build failed (log: $out/build.log)" >&2
    exit 1
fi
echo "fuzz: built in $(($(date +%s) - start)) s; ${secs} s per target"
# `cargo fuzz build --dev` (or -D) builds into debug/, the default into
# release/.
profile=release
for flag in ${RETROLOC_FUZZ_BUILD_FLAGS:-}; do
    case $flag in
        --dev | -D) profile=debug ;;
    esac
done
bin_dir=target/$triple/$profile
failed=()

for t in "${targets[@]}"; do
    bin=$bin_dir/$t
    seeds=corpus/$t
    if [ ! -x "$bin" ] || [ ! -d "$seeds" ]; then
        printf '%-16s FAILED: no binary %s or no corpus %s\n' "$t" "$bin" "$seeds"
        failed+=("$t")
        continue
    fi
    mkdir -p "$out/$t/corpus" "$out/$t/artifacts"
    args=(-max_total_time="$secs" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1
        -artifact_prefix="$out/$t/artifacts/")
    dict=$(dict_of "$t")
    if [ -n "$dict" ]; then
        args+=(-dict="$dict")
    fi
    log=$out/$t/fuzz.log
    rc=0
    "$bin" "${args[@]}" "$out/$t/corpus" "$seeds" >"$log" 2>&1 || rc=$?

    # A run that dies while loading its corpus prints no stats: no match
    # is no error here.
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1) || true
    rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1) || true
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | cut -d' ' -f2) || true
    ft=$(grep -o 'ft: [0-9]*' "$log" | tail -1 | cut -d' ' -f2) || true
    crash=$(find "$out/$t/artifacts" -type f ! -name 'slow-unit-*' | head -1) || true
    if [ "$rc" -eq 0 ] && [ -z "$crash" ]; then
        result=ok
    else
        what=$(grep -m1 -oE 'ERROR: libFuzzer: [a-z-]+|ERROR: AddressSanitizer: [a-z-]+|panicked at [^:]*:[0-9]+|ERROR: LeakSanitizer' "$log") || true
        if [[ $what == panicked* ]]; then
            what="$what: $(grep -m1 -A1 'panicked at' "$log" | tail -1)" || true
        fi
        result="FAILED (exit $rc${what:+, $what}): input ${crash:-(none written)}, log $log"
        failed+=("$t")
    fi
    printf '%-16s %12s execs %8s exec/s  cov: %-6s ft: %-6s %s\n' \
        "$t" "${execs:-?}" "${rate:-?}" "${cov:-?}" "${ft:-?}" "$result"
done

if [ ${#failed[@]} -gt 0 ]; then
    echo "fuzz: FAILED: ${failed[*]} (reproduce: cd fuzz && cargo +nightly fuzz run TARGET INPUT; logs and inputs in $out)" >&2
    exit 1
fi
if [ -z "${RETROLOC_FUZZ_OUT:-}" ]; then
    rm -rf "$out"
fi
echo "fuzz: ok: ${#targets[@]} targets, ${secs} s each"
