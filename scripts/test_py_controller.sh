#!/usr/bin/env bash
# scripts/py_controller.py against real loops (a venv from scripts/py_venv.sh):
#  1. lockstep, the Python controller the only one (auvctl run --await-controller): it reaches
#     the set-point; its τ equals the Rust lmpc's on the same inputs (auvctl replay --scheme
#     lmpc on the run's recorded estimates) and `auvctl sim --scheme lmpc` with the same seed
#     to 1e-9; its .hlog is in auvctl report (language python);
#  2. realtime at the 200 ms tick, Rust lmpc active: the Python controller joins as a standby,
#     is listed by `auvctl controllers`, is swapped to, from and to again, then SIGKILLed while
#     active → failover to the Rust standby; a controller of one's own (scripts/pd_controller.py,
#     --scheme custom) joins too and is swapped to for the rest of the run; 0 missed ticks, the
#     set-point reached; a second Python controller with a taken id is refused;
#  3. the .hgrm of every Python controller's latency log, written by auvctl, is what
#     HdrHistogram's Java HistogramLogProcessor prints for the .hlog.
#
#   scripts/test_py_controller.sh [VENV_DIR]     (default: target/py-venv; reused if present)
#
# Prints the largest |Δτ| it measured. Needs what scripts/py_venv.sh needs and the release
# auvctl (built if missing).
set -euo pipefail
cd "$(dirname "$0")/.."

python=$(scripts/py_venv.sh "${1:-target/py-venv}")
[ -x target/release/auvctl ] || cargo build --release --quiet
auvctl=target/release/auvctl

work=$(mktemp -d)
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
    for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
    [ -n "${KEEP_WORK:-}" ] && echo "test_py_controller: kept $work" >&2 || rm -rf "$work"
}
trap cleanup EXIT
fail() { echo "test_py_controller: FAILED: $*" >&2; for f in "$work"/*.out; do echo "--- $f" >&2; tail -20 "$f" >&2; done; exit 1; }

# ---- 1. lockstep, the Python controller active from tick 0 ------------------------------------
# Without the drifting current, as the closed-loop tests reach the set-point (tests/util.rs).
calm=(--set 'disturbance.drift_std=[0.0, 0.0]')
seed=5
$auvctl run --scheme lmpc --seed $seed "${calm[@]}" --await-controller --out "$work/lock" >"$work/lock.out" 2>&1 &
run=$!
pids+=("$run")
"$python" scripts/py_controller.py --run "$work/lock" --id 1 --timeout 60 >"$work/lock-py.out" 2>&1 ||
    fail "the Python controller of the lockstep run"
wait "$run" || fail "the lockstep run"
$auvctl sim --scheme lmpc --seed $seed "${calm[@]}" --out "$work/sim" >/dev/null
$auvctl replay "$work/lock" --id 1 --scheme lmpc >"$work/replay.out" 2>&1 || fail "auvctl replay"
$auvctl report "$work/lock" >"$work/report.out" 2>&1 || fail "auvctl report"

"$python" - "$work" <<'EOF'
import csv, json, sys
work = sys.argv[1]
rows = lambda path: list(csv.DictReader(open(path)))
run, sim = rows(f"{work}/lock/trajectory.csv"), rows(f"{work}/sim/trajectory.csv")
assert len(run) == len(sim) == 100, (len(run), len(sim))
assert {r["controller"] for r in run} == {"1"}, "every tick applied the Python controller's command"
# Tolerances: 1e-9 N, the issue's; the two compute the same closed form in a different order
# of floating-point operations (numpy's BLAS and LU vs nalgebra and our Cholesky), so they
# differ by rounding (~1e-14 N on τ of ~20 N), not by formulation.
tau = ["tau_x", "tau_y", "tau_n"]
replay = rows(f"{work}/lock/replay-lmpc.csv")
same_inputs = max(abs(float(r[c]) - float(r["applied_" + c])) for r in replay for c in tau)
vs_sim = max(abs(float(a[c]) - float(b[c])) for a, b in zip(run, sim) for c in tau)
states = max(abs(float(a[c]) - float(b[c])) for a, b in zip(run, sim) for c in ["x", "y", "psi", "u", "v", "r"])
assert len(replay) == 100, len(replay)
assert same_inputs <= 1e-9, f"Python vs Rust lmpc on the same recorded inputs: max |Δτ| {same_inputs:g} N"
assert vs_sim <= 1e-9 and states <= 1e-9, f"vs auvctl sim: max |Δτ| {vs_sim:g} N, max |Δx| {states:g}"
summary = json.load(open(f"{work}/lock/summary.json"))
e = summary["final_error"]
# The closed-loop tests' tolerance with the filter in the loop (tests/closed_loop.rs).
assert abs(e[0]) <= 0.10 and abs(e[1]) <= 0.10 and abs(e[2]) <= 0.14, f"final error {e}"
assert summary["missed_ticks"] == 0, summary["missed_ticks"]
report = json.load(open(f"{work}/lock/report/report.json"))
(c,) = report["controllers"]
assert (c["id"], c["scheme"], c["language"]) == (1, "lmpc", "python"), c
assert c["compute_us"]["count"] == 100 and c["compute_us"]["p50"] > 0, c["compute_us"]
md = open(f"{work}/lock/report/report.md").read()
assert "| 1 lmpc (python) | 100 |" in md, "the report's controller table names the Python controller"
print(f"test_py_controller: lockstep: max |Δτ| {same_inputs:.3g} N vs the Rust lmpc on the same inputs, "
      f"{vs_sim:.3g} N and max |Δx| {states:.3g} vs auvctl sim; final error {e}; "
      f"compute p50 {c['compute_us']['p50']:.1f} µs (python)")
EOF

# ---- 2. realtime, the Python controller a standby swapped in and out, then killed --------------
$auvctl run --scheme lmpc --seed 7 "${calm[@]}" --clock realtime --set scenario.ticks=100 --out "$work/rt" >"$work/rt.out" 2>&1 &
run=$!
pids+=("$run")
"$python" scripts/py_controller.py --run "$work/rt" --id 2 --timeout 60 >"$work/rt-py.out" 2>&1 &
py=$!
pids+=("$py")
"$python" scripts/py_controller.py --run "$work/rt" --id 3 --timeout 60 --scheme custom \
    --controller scripts/pd_controller.py:PdController >"$work/rt-pd.out" 2>&1 &
pids+=("$!")
controllers() { $auvctl controllers --run "$work/rt"; }
# Until the supervisor lists it as a standby that has answered (it joins from its heartbeat).
for _ in $(seq 100); do
    controllers 2>/dev/null | grep -Eq '^ +2 +lmpc +python +local +standby' && break
    sleep 0.1
done
controllers | grep -Eq '^ +2 +lmpc +python +local +standby' || fail "controller 2 is not listed as a python standby"
for _ in $(seq 50); do
    controllers 2>/dev/null | grep -Eq '^ +3 +custom +python +local +standby' && break
    sleep 0.1
done
controllers | grep -Eq '^ +3 +custom +python +local +standby' || fail "controller 3 is not listed as a custom python standby"
# An id that is taken is refused by the Python controller itself.
if "$python" scripts/py_controller.py --run "$work/rt" --id 1 --timeout 5 >"$work/clash.out" 2>&1; then
    fail "a second controller with id 1 was not refused"
fi
grep -q "controller id 1 is taken" "$work/clash.out" || fail "the id clash's message"
# Each swap waits until the plant has ticked past the tick it takes effect at (the swap's
# answer names it: "controller 2 becomes active from tick K"), not for a time: the supervisor
# takes a swap at once, the plant carries it out at K, and a second swap before K would
# supersede the first.
plant_tick() { controllers 2>/dev/null | sed -n 's/^plant at tick \([0-9]*\),.*/\1/p'; }
swap_to() {
    local answer from
    answer=$($auvctl swap --run "$work/rt" --to "$1") || fail "the swap to controller $1"
    from=$(sed -n 's/.*becomes active from tick \([0-9]*\).*/\1/p' <<<"$answer")
    [ -n "$from" ] || fail "the swap's answer names no tick: $answer"
    for _ in $(seq 300); do
        [ "$(plant_tick)" -gt "$from" ] 2>/dev/null && break
        sleep 0.1
    done
    [ "$(plant_tick)" -gt "$from" ] || fail "the plant did not reach tick $from in 30 s after the swap to $1"
    controllers | grep -Eq "^ +$1 +lmpc +$2 +local +active" || fail "controller $1 is not active after the swap to it"
}
swap_to 2 python
swap_to 1 rust
swap_to 2 python
kill -KILL "$py"
wait "$py" 2>/dev/null || true
# The failover to controller 1 shows in the table; once the plant has ticked twice more (so
# that it applied the failover, rather than this later swap superseding it), the PD
# controller takes the rest.
for _ in $(seq 50); do
    controllers 2>/dev/null | grep -Eq '^ +1 +lmpc +rust +active' && break
    sleep 0.1
done
since=$(plant_tick)
for _ in $(seq 50); do
    [ "$(plant_tick)" -ge $((since + 2)) ] && break
    sleep 0.1
done
$auvctl swap --run "$work/rt" --to 3 >/dev/null || fail "the swap to the custom controller"
wait "$run" || fail "the realtime run"

"$python" - "$work" <<'EOF'
import json, sys
work = sys.argv[1]
summary = json.load(open(f"{work}/rt/summary.json"))
swaps = [(s["from"], s["to"], s["reason"]) for s in summary["swaps"]]
assert swaps == [(1, 2, "manual"), (2, 1, "manual"), (1, 2, "manual"), (2, 1, "failover"), (1, 3, "manual")], swaps
assert summary["missed_ticks"] == 0, f"missed ticks {summary['missed_ticks']}"
e = summary["final_error"]
assert abs(e[0]) <= 0.10 and abs(e[1]) <= 0.10 and abs(e[2]) <= 0.14, f"final error {e}"
events = [json.loads(line) for line in open(f"{work}/rt/events.jsonl")]
joined = [e for e in events if e["event"] == "controller_joined"]
assert sorted((e["id"], e["scheme"], e["detail"].split(",")[0]) for e in joined) == [(2, "lmpc", "python"), (3, "custom", "python")], joined
refused = [e for e in events if e["event"] == "join_refused"]
assert refused == [], f"the clashing controller refused itself before it sent a heartbeat: {refused}"
assert any(e["event"] == "controller_exited" and e["id"] == 2 for e in events), "the kill was noticed"
print(f"test_py_controller: realtime: swaps {swaps}, 0 missed ticks, final error {e}")
EOF
$auvctl report "$work/rt" >/dev/null || fail "auvctl report of the realtime run"
grep -q '| 2 lmpc (python) |' "$work/rt/report/report.md" || fail "the realtime report lists the Python controller"
grep -q '| 3 custom (python) |' "$work/rt/report/report.md" || fail "the realtime report lists the custom controller"
# ---- 3. the Python controllers' .hgrm: written by auvctl, what HdrHistogram's Java tools print --
# The Python side writes only the .hlog (PyPI hdrhistogram prints another percentile table);
# auvctl writes every .hgrm from it when the run ends. Java's HistogramLogProcessor must print
# exactly that .hgrm for each: the lockstep controller, the SIGKILLed one (its log up to the
# kill) and the custom one.
jar=/usr/share/java/hdrhistogram.jar
{ [ -f "$jar" ] && command -v java >/dev/null; } ||
    fail "HdrHistogram's Java tools are missing (apt-get install default-jre-headless libhdrhistogram-java)"
compared=0
for hlog in "$work"/lock/latency/controller-1.*.hlog "$work"/rt/latency/controller-[23].*.hlog; do
    hgrm=${hlog%.hlog}.hgrm
    [ -f "$hgrm" ] || fail "no $hgrm: auvctl did not write the .hgrm of a Python controller's log"
    java -cp "$jar" org.HdrHistogram.HistogramLogProcessor -i "$hlog" -outputValueUnitRatio 1000 \
        >"$work/java.out" 2>"$work/java.err" || fail "Java's HistogramLogProcessor on $hlog"
    # The processor runs in a thread of its own: an exception there still exits 0.
    if grep -v '^Picked up ' "$work/java.err" | grep -q .; then
        fail "Java's HistogramLogProcessor complained about $hlog: $(cat "$work/java.err")"
    fi
    # Java prints the log's StartTime first; the .hgrm holds the table alone.
    sed '1{/^#\[StartTime: /d;}' "$work/java.out" >"$work/java.hgrm"
    cmp -s "$work/java.hgrm" "$hgrm" ||
        fail "$hgrm is not what Java prints for its .hlog: $(diff "$work/java.hgrm" "$hgrm" | head -5)"
    compared=$((compared + 1))
done
[ "$compared" = 6 ] || fail "compared $compared .hgrm files, expected 6 (2 files × 3 Python controllers)"
echo "test_py_controller: the $compared .hgrm of the Python controllers are what Java's HistogramLogProcessor prints"
echo "test_py_controller: ok"
