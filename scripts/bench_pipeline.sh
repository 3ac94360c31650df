#!/usr/bin/env bash
# Pipeline benchmarks (the numbers in the README's "Performance" section), from one run:
#   1. transport: plant → estimator → no-op controller → plant, lockstep, 5 000 ticks, for each
#      --wait mode (block, spin, adaptive): loop latency p50/p99/p99.9 and the CPU each process
#      used per second of wall time;
#   2. the same no-op loop on the realtime clock at the chapter's 200 ms tick (misses must be 0)
#      and at 20 ms, for each mode;
#   3. the machine's timer slack: how late a short sleep ends with Linux's default and with the
#      1 ns the realtime stages set (ipc::waiting::precise_timers);
#   4. lockstep tick cost: `auvctl run` against `auvctl sim`, 5 000 ticks, every scheme at the
#      default N9/Nu1, as a ratio of wall times (default --wait);
#   5. experiment 1 end to end (`auvctl exp`, 240 loops): kept processes (the default) against
#      --fresh-processes, one job and two, wall s and the loops' median start-up and ticking;
#   6. load: realtime at a 1 ms period for 10 000 ticks per scheme (misses);
#   7. misses per 1 000 realtime ticks for periods from 20 ms down to 0.5 ms, beside the
#      machine's own baseline (plain sleeps that overshoot by half a period).
# Run it alone: the machine is shared and every number is wall-clock. CPU is in % of one core,
# from /proc/<pid>/schedstat, start-up and shutdown excluded (scripts/cpu_of_run.py).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
auvctl=target/release/auvctl
cpu="python3 scripts/cpu_of_run.py"
out=$(mktemp -d "${TMPDIR:-/tmp}/auvmpc-bench.XXXXXX")
trap 'rm -rf "$out"' EXIT
echo "machine: $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg), $(date -u +%FT%TZ)"

field() { # field FILE python-expression-over-d
    python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print($2)" "$1"
}
latency() { # latency SUMMARY: p50/p99/p99.9 of the loop latency in µs
    field "$1" '"p50 %.1f  p99 %.1f  p99.9 %.1f" % tuple(d["pipeline"]["loop_latency_us"][k] for k in ("p50", "p99", "p999"))'
}
fallbacks() { # fallbacks DIR: inputs that missed the spin window, per process
    grep -ho 'spin_fallbacks=[0-9]*' "$1"/logs/auv-*.log | cut -d= -f2 | paste -sd/ -
}

echo "== transport round trip (no-op controller, lockstep, 5000 ticks): loop latency µs, CPU % of a core"
for mode in block spin adaptive; do
    dir="$out/transport-$mode"
    usage=$($cpu --skip 0.05 -- "$auvctl" run --scheme lmpc --noop-controller --wait "$mode" --out "$dir" --set scenario.ticks=5000 2>/dev/null)
    echo "$mode: $(latency "$dir/summary.json")  | ticking $(field "$dir/summary.json" '"%.2f" % d["pipeline"]["wall_time_s"]') s | CPU $usage | spin fallbacks $(fallbacks "$dir")"
done

for period in 200 20; do
    ticks=$((period == 200 ? 50 : 500))
    echo "== realtime no-op loop, ${period} ms period, $ticks ticks: loop latency µs, misses, CPU % of a core"
    for mode in block spin adaptive; do
        dir="$out/realtime-$period-$mode"
        usage=$($cpu --skip 1 -- "$auvctl" run --scheme lmpc --noop-controller --wait "$mode" --clock realtime --period-ms "$period" --out "$dir" --set scenario.ticks=$ticks 2>/dev/null)
        echo "$mode: $(latency "$dir/summary.json")  missed $(field "$dir/summary.json" 'd["missed_ticks"]') | CPU $usage | spin fallbacks $(fallbacks "$dir")"
    done
done

echo "== timer slack: how late a 1 ms sleep after 18 ms idle ends (300 sleeps; µs p50/p90/p99)"
python3 - <<'PY'
import ctypes, time
libc = ctypes.CDLL(None, use_errno=True)
PR_SET_TIMERSLACK = 29
def overshoot(label):
    late = []
    for _ in range(300):
        time.sleep(0.018)
        t = time.perf_counter()
        time.sleep(0.001)
        late.append((time.perf_counter() - t - 0.001) * 1e6)
    late.sort()
    print(f"{label}: p50 {late[150]:.1f}  p90 {late[270]:.1f}  p99 {late[297]:.1f}")
overshoot("default slack (50 µs)")
# prctl is variadic over unsigned longs: every argument is passed as one.
zero = ctypes.c_ulong(0)
if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(1), zero, zero, zero) != 0:
    raise SystemExit(f"prctl(PR_SET_TIMERSLACK) failed: errno {ctypes.get_errno()}")
overshoot("slack 1 ns (what the realtime stages set)")
PY

echo "== lockstep tick cost, 5000 ticks, N9/Nu1: wall s of auvctl sim vs auvctl run (--wait adaptive)"
for scheme in lmpc rnn qp nmpc; do
    python3 - "$auvctl" "$scheme" "$out" <<'PY'
import json, subprocess, sys, time
auvctl, scheme, out = sys.argv[1:]
def wall(cmd, dirname):
    t = time.perf_counter()
    subprocess.run([auvctl, cmd, "--scheme", scheme, "--out", f"{out}/{dirname}", "--set", "scenario.ticks=5000"],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t
sim = wall("sim", f"cost-sim-{scheme}")
run = wall("run", f"cost-run-{scheme}")
ticking = json.load(open(f"{out}/cost-run-{scheme}/summary.json"))["pipeline"]["wall_time_s"]
same = open(f"{out}/cost-sim-{scheme}/trajectory.csv", "rb").read() == open(f"{out}/cost-run-{scheme}/trajectory.csv", "rb").read()
print(f"{scheme}: sim {sim:.3f} s, run {run:.3f} s (ticking {ticking:.3f} s), ratio {run / sim:.2f}; "
      f"per tick sim {sim / 5e3 * 1e6:.1f} µs, run {ticking / 5e3 * 1e6:.1f} µs; byte-identical {same}")
PY
done

echo "== experiment 1 end to end (240 loops): wall s; per loop median start-up and ticking ms"
for jobs in 1 2; do
    for how in kept fresh; do
        flag=(); [ "$how" = fresh ] && flag=(--fresh-processes)
        python3 - "$auvctl" "$out/exp1-$how-$jobs" "$jobs" "$how" "${flag[@]}" <<'PY'
import glob, json, statistics, subprocess, sys, time
auvctl, root, jobs, how, *flag = sys.argv[1:]
t = time.perf_counter()
subprocess.run([auvctl, "exp", "--config", "config/exp1.toml", "--quiet", "--jobs", jobs, "--out", root, *flag],
               check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
wall = time.perf_counter() - t
runs = [json.load(open(f))["pipeline"] for f in glob.glob(f"{root}/exp1/latest/runs/*/summary.json")]
median = lambda key: statistics.median(r[key] for r in runs) * 1e3
print(f"--jobs {jobs}, {how} processes: {len(runs)} loops in {wall:.2f} s; "
      f"start-up {median('startup_s'):.1f} ms, ticking {median('wall_time_s'):.1f} ms")
PY
    done
done

echo "== realtime, 1 ms period, 10000 ticks: misses and compute µs (pipeline HDR)"
for scheme in lmpc rnn nmpc; do
    rc=0
    "$auvctl" run --scheme "$scheme" --out "$out/load-$scheme" --clock realtime --period-ms 1 --set scenario.ticks=10000 >/dev/null 2>&1 || rc=$?
    if [ "$rc" -ne 0 ]; then
        echo "$scheme: stopped, exit $rc (exit 4: --max-misses deadlines missed in a row)"
        continue
    fi
    s="$out/load-$scheme/summary.json"
    echo "$scheme: missed $(field "$s" 'd["missed_ticks"]') / 10000, compute p50 $(field "$s" 'd["pipeline"]["controllers"][0]["compute_us"]["p50"]') p99 $(field "$s" 'd["pipeline"]["controllers"][0]["compute_us"]["p99"]'), loop p99 $(field "$s" 'd["pipeline"]["loop_latency_us"]["p99"]')"
done

echo "== misses per 1000 realtime ticks by period (deadline = period/2)"
printf '%-8s' period; for scheme in lmpc rnn nmpc; do printf '%8s' "$scheme"; done; echo "   machine: sleeps overshooting period/2"
for period in 20 10 5 2 1 0.5; do
    printf '%-8s' "$period"
    for scheme in lmpc rnn nmpc; do
        # A loop that misses --max-misses deadlines in a row stops (exit 4, no summary):
        # printed as "stop", not a count.
        if "$auvctl" run --scheme "$scheme" --out "$out/period-$scheme-$period" --clock realtime --period-ms "$period" --set scenario.ticks=1000 >/dev/null 2>&1; then
            printf '%8s' "$(field "$out/period-$scheme-$period/summary.json" 'd["missed_ticks"]')"
        else
            printf '%8s' "stop"
        fi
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
