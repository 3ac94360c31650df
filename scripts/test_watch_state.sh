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

"$python" - "$work/run/trajectory.csv" "$work/watched.csv" "$ticks" <<'EOF'
import csv, sys
trajectory, watched, ticks = sys.argv[1], sys.argv[2], int(sys.argv[3])
columns = ["tick", "t", "x", "y", "psi", "u", "v", "r", "xhat", "yhat", "psihat", "uhat", "vhat", "rhat"]
with open(trajectory) as f:
    recorded = [[row[c] for c in columns] for row in csv.DictReader(f)]
with open(watched) as f:
    seen = list(csv.DictReader(f))
assert list(seen[0].keys()) == columns, f"watched columns {list(seen[0].keys())}"
seen = [[row[c] for c in columns] for row in seen]
assert len(recorded) == ticks, f"trajectory.csv has {len(recorded)} rows, expected {ticks}"
assert len(seen) == ticks, f"the reader got {len(seen)} of {ticks} ticks"
late = 0
for want, got in zip(recorded, seen):
    # Both sides print floats in shortest round-trip form; compare the numbers they denote,
    # exactly: the samples carry the same f64 bits the plant wrote to trajectory.csv.
    want, got = [float(v) for v in want], [float(v) for v in got]
    if all(v != v for v in want[8:]):
        # The plant closed this tick before the estimate reached it (a realtime tick late on
        # a loaded machine: trajectory.csv says NaN). The reader's estimate of that tick has
        # nothing to be compared with; its state still has.
        late += 1
        want, got = want[:8], got[:8]
    assert want == got, f"tick {int(want[0])}: {want} != {got}"
print(f"test_watch_state: {ticks} ticks received, every value equal to trajectory.csv"
      + (f" ({late} ticks the plant closed before its estimate came: states compared)" if late else ""))
EOF
