#!/usr/bin/env bash
# Pipeline benchmarks (the numbers in the README's "Performance" section):
#   1. transport: plant → estimator → no-op controller → plant, lockstep, 10 000 ticks, with
#      blocking wake-ups and with busy polling;
#   2. load: realtime at a 1 ms period for 10 000 ticks per scheme (misses);
#   3. misses per 1 000 realtime ticks for periods from 20 ms down to 0.5 ms, beside the
#      machine's own baseline (plain sleeps that overshoot by half a period).
# Run it alone: the machine is shared and every number is wall-clock.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
auvctl=target/release/auvctl
out=$(mktemp -d "${TMPDIR:-/tmp}/auvmpc-bench.XXXXXX")
trap 'rm -rf "$out"' EXIT

field() { # field FILE python-expression-over-d
    python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print($2)" "$1"
}

echo "== transport round trip (no-op controller, lockstep, 10000 ticks): loop latency µs"
for mode in block busy; do
    flag=(); [ "$mode" = busy ] && flag=(--busy-poll)
    "$auvctl" run --scheme lmpc --noop-controller --out "$out/transport-$mode" --set scenario.ticks=10000 "${flag[@]}" >/dev/null
    s="$out/transport-$mode/summary.json"
    echo "$mode: p50 $(field "$s" 'd["pipeline"]["loop_latency_us"]["p50"]')  p99 $(field "$s" 'd["pipeline"]["loop_latency_us"]["p99"]')  max $(field "$s" 'd["pipeline"]["loop_latency_us"]["max"]')"
done

echo "== realtime, 1 ms period, 10000 ticks: misses and compute µs (pipeline HDR)"
for scheme in lmpc rnn nmpc; do
    "$auvctl" run --scheme "$scheme" --out "$out/load-$scheme" --clock realtime --period-ms 1 --set scenario.ticks=10000 >/dev/null
    s="$out/load-$scheme/summary.json"
    echo "$scheme: missed $(field "$s" 'd["missed_ticks"]') / 10000, compute p50 $(field "$s" 'd["pipeline"]["controllers"][0]["compute_us"]["p50"]') p99 $(field "$s" 'd["pipeline"]["controllers"][0]["compute_us"]["p99"]'), loop p99 $(field "$s" 'd["pipeline"]["loop_latency_us"]["p99"]')"
done

echo "== misses per 1000 realtime ticks by period (deadline = period/2)"
printf '%-8s' period; for scheme in lmpc rnn nmpc; do printf '%8s' "$scheme"; done; echo "   machine: sleeps overshooting period/2"
for period in 20 10 5 2 1 0.5; do
    printf '%-8s' "$period"
    for scheme in lmpc rnn nmpc; do
        "$auvctl" run --scheme "$scheme" --out "$out/period-$scheme-$period" --clock realtime --period-ms "$period" --set scenario.ticks=1000 >/dev/null
        printf '%8s' "$(field "$out/period-$scheme-$period/summary.json" 'd["missed_ticks"]')"
    done
    # The same machine's baseline, without auvmpc: 1000 sleeps of one period, counting those
    # that overshoot by more than half a period (what would be a miss).
    python3 - "$period" <<'PY'
import sys, time
period = float(sys.argv[1]) / 1e3
late = 0
for _ in range(1000):
    t = time.perf_counter()
    time.sleep(period)
    late += (time.perf_counter() - t - period) > period / 2
print(f"   {late}")
PY
done
