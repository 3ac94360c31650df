#!/usr/bin/env bash
# Reruns the chapter's experiments end to end — every closed loop as plant, estimator and
# controller processes over iceoryx2 — and writes their reports beside the thesis's numbers.
#
#   scripts/run_all.sh exp1 | exp2 | exp3 | all [auvctl exp flags: --jobs J, --out DIR, --set k=v, --quiet]
#   scripts/run_all.sh envelope [--quick] [--pipeline] [auvctl exp flags]
#   scripts/run_all.sh swap [--out DIR]
#
# exp1: Tables 3.2–3.6 and Figures 3.3–3.11 (config/exp1.toml); exp2: Table 3.7
# (config/exp2.toml); exp3: every scheme with and without offset-free estimation across hard
# scenario cells (config/exp3.toml; ours, not the chapter's). Reports go to
# runs/<exp>/<timestamp>/report.md (runs/<exp>/latest is the newest). The release binaries are
# built first if they are missing or stale.
#
# envelope: where each scheme works (config/envelope.toml): both readings × every scheme ×
# N × Nu × set-point distance × yaw-rate limit × current × 10 seeds, 32 400 loops in process
# on every core (--jobs J to change). --quick: 3 seeds, N ∈ {9, 20}, Nu ∈ {1, 3}, distances
# 1× and 3×, no limit or 0.05 rad/s, no current or 0.5 m/s (768 loops). --pipeline: every loop
# as plant, estimator and controller processes over iceoryx2 (lockstep) instead.
#
# swap: the hot-swap scenario, 20 s in real time at the chapter's tick and set-point: NMPC
# active from the start; an MPC-RNN standby joins at 5 s; swap to it at 10 s; the NMPC
# process is stopped at 12 s; a linear MPC process joins at 14 s; the active MPC-RNN process
# is SIGKILLed at 16 s (failover to linear MPC). Every step is an `auvctl` command on the
# running loop, timed by the loop's own ticks. The run and its report (auvctl report) go to
# runs/swap/<timestamp>/ (or --out DIR); it exits 3 if any tick was missed.
set -euo pipefail
cd "$(dirname "$0")/.."

usage() {
    echo "usage: scripts/run_all.sh exp1|exp2|exp3|all [--jobs J] [--out DIR] [--set key=value ...] [--quiet]" >&2
    echo "       scripts/run_all.sh envelope [--quick] [--pipeline] [--jobs J] [--out DIR] [--set key=value ...] [--quiet]" >&2
    echo "       scripts/run_all.sh swap [--out DIR]" >&2
}

# AUVCTL=path/to/auvctl uses that build (its sibling binaries too) instead of building one.
# AUVMPC_FEATURES=link builds with those cargo features (the Zenoh link), as the test command does;
# AUVMPC_ALL_TARGETS=1 builds the test targets too, in the same invocation (see below).
auvctl=${AUVCTL:-target/release/auvctl}

# The swap scenario; $1 is the run directory.
swap_scenario() {
    local dir=$1
    "$auvctl" run --scheme nmpc --id 1 --clock realtime --seed 1 --config config/exp1.toml \
        --set scenario.ticks=100 --out "$dir" &
    local run_pid=$!
    trap 'kill -INT "$run_pid" 2>/dev/null; wait "$run_pid"; exit 130' INT TERM

    # Waits until the plant has recorded tick $1 (the header is the first line).
    at_tick() {
        while [ ! -f "$dir/trajectory.csv" ] || [ "$(wc -l <"$dir/trajectory.csv")" -lt $(($1 + 2)) ]; do
            if ! kill -0 "$run_pid" 2>/dev/null; then
                echo "run_all: the loop ended before tick $1; see $dir/logs/" >&2
                exit 1
            fi
            sleep 0.01
        done
        echo "run_all: t = $(($1 / 5)) s (tick $1): ${*:2}" >&2
    }
    ctl() { "$auvctl" "$1" --run "$dir" "${@:2}"; }

    at_tick 25 "start an MPC-RNN standby"
    # --wait: on a loaded machine a new process's first command can take several ticks.
    ctl start-controller --scheme rnn --id 2 --wait
    at_tick 50 "swap to it"
    ctl swap --to 2
    at_tick 60 "stop the NMPC process"
    ctl stop-controller 1
    at_tick 70 "start a linear MPC standby"
    ctl start-controller --scheme lmpc --id 3 --wait
    at_tick 80 "SIGKILL the active MPC-RNN process"
    local pid
    pid=$(ctl controllers | awk '$1 == 2 && $5 == "active" { print $6 }')  # id scheme language where role pid …
    if [ -z "$pid" ]; then
        echo "run_all: controller 2 is not the active one at tick 80:" >&2
        ctl controllers >&2
        exit 1
    fi
    local now
    now=$(date +%s%N)
    kill -KILL "$pid"
    printf '{"time_ns":%s,"tick":%s,"event":"sigkill","id":2,"scheme":"rnn","detail":"kill -9 %s by scripts/run_all.sh swap"}\n' \
        "$now" "$(($(wc -l <"$dir/trajectory.csv") - 2))" "$pid" >"$dir/injected.jsonl"
    wait "$run_pid"
    trap - INT TERM
    "$auvctl" report "$dir"
    local missed
    missed=$(sed -n 's/^  "missed_ticks": \([0-9]*\),*$/\1/p' "$dir/report/report.json")
    if [ "$missed" != 0 ]; then
        echo "run_all: $missed missed tick(s) in the swap scenario (see $dir/report/report.md)" >&2
        grep -h WARN "$dir/logs/auv-plant.log" | head -20 >&2
        exit 3
    fi
}

case "${1:-}" in
    exp1 | exp2 | exp3 | envelope) experiments=("$1") ;;
    swap) experiments=(swap) ;;
    all) experiments=(exp1 exp2 exp3) ;;
    -h | --help)
        usage
        exit 0
        ;;
    *)
        usage
        exit 2
        ;;
esac
shift

if [ -z "${AUVCTL:-}" ]; then
    echo "run_all: building the release binaries (skipped when up to date)" >&2
    # AUVMPC_FEATURES (e.g. `link`): build with these cargo features, as the test command
    # does; AUVMPC_ALL_TARGETS=1: every target too (tests, the bench). Both so that .ci/run
    # compiles once for both commands: a build of the binaries alone resolves the dependencies'
    # features without the dev-dependencies' (clap's `env`, num's, rustix's, …), so the test
    # build would compile ~200 crates again (5 min on 2 cores); and .ci/run lints in this build
    # (clippy-driver as the compiler of our own crates), so the bench is built to be linted.
    targets=(--bins)
    [ -z "${AUVMPC_ALL_TARGETS:-}" ] || targets=(--all-targets)
    cargo build --release --quiet "${targets[@]}" ${AUVMPC_FEATURES:+--features "$AUVMPC_FEATURES"}
fi

if [ "${experiments[0]}" = swap ]; then
    out=runs/swap/$(date -u +%Y%m%dT%H%M%SZ)
    case "${1:-}" in
        --out) out=${2:?--out needs a directory} ;;
        "") ;;
        *)
            usage
            exit 2
            ;;
    esac
    mkdir -p "$(dirname "$out")"
    swap_scenario "$out"
    [ "$out" = "runs/swap/${out#runs/swap/}" ] && ln -sfn "${out#runs/swap/}" runs/swap/latest
    exit 0
fi

if [ "${experiments[0]}" = envelope ]; then
    # --quick and --pipeline are this script's; the rest goes to auvctl exp as it is.
    args=()
    jobs_given=
    for arg in "$@"; do
        case "$arg" in
            --quick)
                args+=(--set experiment.seeds=3 --set 'experiment.horizons=[9, 20]'
                    --set 'experiment.control_horizons=[1, 3]' --set 'experiment.grid.setpoint_scale=[1.0, 3.0]'
                    --set 'experiment.grid.yaw_rate_max=[inf, 0.05]' --set 'experiment.grid.current_speed=[0.0, 0.5]')
                ;;
            --pipeline) args+=(--set experiment.runner=pipeline) ;;
            --jobs | --jobs=*)
                jobs_given=1
                args+=("$arg")
                ;;
            *) args+=("$arg") ;;
        esac
    done
    # In process the loops share nothing: one per core (auvctl exp caps --jobs at the cores).
    [ -n "$jobs_given" ] || args+=(--jobs "$(nproc)")
    set -- "${args[@]}"
fi

for experiment in "${experiments[@]}"; do
    echo "run_all: $experiment" >&2
    "$auvctl" exp --config "config/$experiment.toml" "$@"
done
