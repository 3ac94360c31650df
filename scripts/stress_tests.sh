#!/usr/bin/env bash
# Runs the test suite N times with every core saturated by background load, and reports every
# failure: a test that depends on timing or scheduling fails here first.
#
#   scripts/stress_tests.sh [--runs N] [--load L] [--suite-only] [-- NEXTEST_ARGS...]
#
# Each run starts L busy loops (`yes > /dev/null`, default one per core), runs the README's
# test command (`cargo nextest run --release --features link --no-fail-fast`, with
# NEXTEST_ARGS appended, e.g. `-- -E 'binary(pipeline)'`) and, unless --suite-only, the scripts
# .ci/run runs against live loops (scripts/test_watch_state.sh, scripts/test_py_controller.sh),
# then stops the load by PID. The build is made once, before any load. Logs go to
# target/stress/<UTC time>/run-<i>.log. Exit 0 if every run passed, 1 if any failed (every
# failure is listed), 2 on a usage error.
set -euo pipefail
cd "$(dirname "$0")/.."

runs=3
load=$(nproc)
scripts=1
extra=()
while [ $# -gt 0 ]; do
    case "$1" in
        --runs) runs=${2:?--runs needs a number}; shift 2 ;;
        --load) load=${2:?--load needs a number}; shift 2 ;;
        --suite-only) scripts=0; shift ;;
        --) shift; extra=("$@"); break ;;
        -h | --help) sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "stress_tests: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
[[ "$runs" =~ ^[1-9][0-9]*$ ]] || { echo "stress_tests: --runs $runs: expected a whole number ≥ 1" >&2; exit 2; }
[[ "$load" =~ ^[0-9]+$ ]] || { echo "stress_tests: --load $load: expected a whole number ≥ 0" >&2; exit 2; }

logs=target/stress/$(date -u +%Y%m%d-%H%M%S)
mkdir -p "$logs"
load_pids=()
stop_load() {
    for pid in "${load_pids[@]}"; do
        kill "$pid" 2>/dev/null || true
        wait "$pid" 2>/dev/null || true
    done
    load_pids=()
}
trap stop_load EXIT
trap 'stop_load; exit 130' INT TERM

echo "stress_tests: building (no load yet)" >&2
cargo nextest run --release --features link --no-run >"$logs/build.log" 2>&1 ||
    { cat "$logs/build.log" >&2; echo "stress_tests: the build failed" >&2; exit 1; }
[ "$scripts" = 0 ] || [ -x target/release/auvctl ] || cargo build --release --features link --quiet

failed_runs=0
summary=()
for i in $(seq 1 "$runs"); do
    log=$logs/run-$i.log
    for _ in $(seq 1 "$load"); do
        yes >/dev/null &
        load_pids+=($!)
    done
    started=$(date +%s)
    status=0
    cargo nextest run --release --features link --no-fail-fast "${extra[@]}" >"$log" 2>&1 || status=$?
    if [ "$scripts" = 1 ]; then
        for script in scripts/test_watch_state.sh scripts/test_py_controller.sh; do
            echo "=== $script" >>"$log"
            if ! "$script" >>"$log" 2>&1; then
                echo "        FAIL [script] $script" >>"$log"
                status=1
            fi
        done
    fi
    seconds=$(( $(date +%s) - started ))
    stop_load
    suite=$(grep -E '^ +Summary \[' "$log" | tail -n 1 | sed 's/^ *//' || true)
    failures=$(grep -E '^ +(FAIL|TIMEOUT|SIGSEGV|SIGABRT|LEAK) \[' "$log" | sed 's/^ *//' | sort -u || true)
    if [ "$status" -ne 0 ] || [ -n "$failures" ]; then
        failed_runs=$((failed_runs + 1))
        summary+=("run $i: FAILED in ${seconds} s — ${suite:-no nextest summary (see $log)}")
        while IFS= read -r line; do
            [ -n "$line" ] && summary+=("    $line")
        done <<<"$failures"
    else
        summary+=("run $i: passed in ${seconds} s — $suite")
    fi
    echo "stress_tests: ${summary[-1]}" >&2
done

echo
echo "stress_tests: $runs runs with $load busy loops on $(nproc) cores; logs in $logs"
printf '%s\n' "${summary[@]}"
if [ "$failed_runs" -gt 0 ]; then
    echo "stress_tests: $failed_runs of $runs runs failed"
    exit 1
fi
echo "stress_tests: $runs of $runs runs passed"
