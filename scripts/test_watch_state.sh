#!/usr/bin/env bash
# The Python reader against a real loop: installs the PyPI binding iceoryx2==0.10.0 in a venv
# (scripts/py_venv.sh), runs a loop (realtime, 20 ms a tick) that holds tick 0 until the reader
# is subscribed, and checks that scripts/watch_state.py received every tick with exactly the values of
# trajectory.csv.
#
#   scripts/test_watch_state.sh [VENV_DIR]     (default: target/py-venv; reused if present)
#
# Needs python3 ≥ 3.11 (tomllib) with venv, glibc ≥ 2.34 (the binding's wheel), and the
# release auvctl (built if missing).
set -euo pipefail
cd "$(dirname "$0")/.."

python=$(scripts/py_venv.sh "${1:-target/py-venv}")
[ -x target/release/auvctl ] || cargo build --release --quiet

work=$(mktemp -d)
run_pid=
cleanup() {
    [ -n "$run_pid" ] && kill -INT "$run_pid" 2>/dev/null && wait "$run_pid" 2>/dev/null
    rm -rf "$work"
}
trap cleanup EXIT

ticks=150
# Realtime at 20 ms a tick (3 s), not lockstep: an outside reader is not waited for after tick
# 0, and a lockstep loop runs its 150 ticks in tens of ms, faster than a Python reader drains
# the 64-sample subscriber buffer when the machine is busy (CI lost 15 ticks so). The values
# are the same either way (the seed fixes them; the clock only paces the ticks).
target/release/auvctl run --scheme nmpc --seed 9 --set scenario.ticks=$ticks --wait-for-readers 1 \
    --clock realtime --period-ms 20 --out "$work/run" >"$work/run.out" 2>&1 &
run_pid=$!
"$python" scripts/watch_state.py --run "$work/run" --wait --timeout 60 --quiet --csv "$work/watched.csv"
wait "$run_pid" || { cat "$work/run.out" >&2; exit 1; }
run_pid=

"$python" - "$work/run/trajectory.csv" "$work/watched.csv" "$work/run/plant.json" "$ticks" <<'EOF'
import csv, json, sys
trajectory, watched, plant, ticks = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
columns = ["tick", "t", "x", "y", "psi", "u", "v", "r", "xhat", "yhat", "psihat", "uhat", "vhat", "rhat"]
with open(trajectory) as f:
    recorded = {int(row["tick"]): [row[c] for c in columns] for row in csv.DictReader(f)}
with open(watched) as f:
    seen = list(csv.DictReader(f))
assert seen and list(seen[0].keys()) == columns, f"watched columns {list(seen[0].keys()) if seen else []}"
seen = [[row[c] for c in columns] for row in seen]
assert sorted(recorded) == list(range(ticks)), f"trajectory.csv has {len(recorded)} ticks, expected 0…{ticks - 1}"
# A realtime tick whose slot and deadline passed before the plant could publish it (the plant
# starved on a loaded machine) is recorded with τ held but never published: plant.json counts
# it as `lost`. Every published tick must reach the reader, once, in order.
with open(plant) as f:
    lost = json.load(f)["lost"]
got = [int(row[0]) for row in seen]
assert got == sorted(set(got)), f"the reader got ticks out of order or twice: {got}"
assert len(got) + lost == ticks, (
    f"the reader got {len(got)} ticks and the plant lost {lost}: {len(got)} + {lost} is not the {ticks} ticks run")
late = 0
for row in seen:
    want = recorded[int(row[0])]
    # Both sides print floats in shortest round-trip form; compare the numbers they denote,
    # exactly: the samples carry the same f64 bits the plant wrote to trajectory.csv.
    want, got_row = [float(v) for v in want], [float(v) for v in row]
    if all(v != v for v in want[8:]):
        # The plant closed this tick before the estimate reached it (a realtime tick late on
        # a loaded machine: trajectory.csv says NaN). The reader's estimate of that tick has
        # nothing to be compared with; its state still has.
        late += 1
        want, got_row = want[:8], got_row[:8]
    assert want == got_row, f"tick {int(want[0])}: {want} != {got_row}"
print(f"test_watch_state: {len(seen)} of {ticks} ticks received, every value equal to trajectory.csv"
      + (f"; {lost} lost by the plant (never published)" if lost else "")
      + (f" ({late} ticks the plant closed before its estimate came: states compared)" if late else ""))
EOF
