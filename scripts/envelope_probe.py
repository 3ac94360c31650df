#!/usr/bin/env python3
"""The reduced envelope of issue 26, measured: every scheme far from the chapter's set-point
with a tight yaw-rate limit, judged on the vehicle (trajectory.csv), not on the solver's status.

    scripts/envelope_probe.py --out DIR [--seeds 3] [--jobs 2] [--set KEY=VALUE ...]

Runs `auvctl sim` (in-process loops; AUVCTL=path/to/auvctl picks the build, default
target/release/auvctl — build it first with `cargo build --release`) for scheme ∈ {lmpc, qp,
rnn, nmpc} × Nu ∈ {1, 3} × N ∈ {9, 50} × seeds, each 1000 ticks (200 s) to the set-point
(7.2 m, 6.0 m, π/4) — 3× the chapter's distance — with mpc.yaw_rate_max = 0.05 rad/s, plus the
`--set` overrides (e.g. `--set model.structure=coupled --set nmpc.method=sqp --set
mpc.terminal_cost=dare`, the issue's cell; `--set estimator.filter=truth` to take the
estimator out). Each run writes DIR/<scheme>-N<n>-Nu<nu>-<seed>/.

A run **arrives** when, over its last 5 s (25 rows), the true position error stays < 0.2 m and
the true heading error < 0.05 rad; it **holds the limit** when the plant's peak |r| is
≤ 1.15 r_max (linear MPC is unconstrained by design: its peak is reported, not judged). A run
auvctl stops (a diverged estimate, exit 4) is `diverged`. Prints one markdown row per cell:
arrivals, limit held, the median and largest peak |r|/r_max, and the median count of ticks
whose status is not `solved`. Plain Python, no third-party packages."""

import argparse
import concurrent.futures
import csv
import math
import os
import statistics
import subprocess
import sys

SETPOINT = (7.2, 6.0, math.pi / 4)
YAW_RATE_MAX = 0.05
TICKS = 1000
TAIL_ROWS = 25  # the last 5 s at Ts = 0.2 s
SCHEMES = ("lmpc", "qp", "rnn", "nmpc")
CELLS = [(n, nu) for nu in (1, 3) for n in (9, 50)]


def run(auvctl, out, scheme, n, nu, seed, extra):
    """Runs one loop; returns (run dir, auvctl's exit code, its stderr's last line)."""
    run_dir = os.path.join(out, f"{scheme}-N{n}-Nu{nu}-{seed}")
    command = [
        auvctl, "sim", "--scheme", scheme, "--seed", str(seed), "--out", run_dir, "--force",
        "--set", f"mpc.horizon={n}", "--set", f"mpc.control_horizon={nu}",
        "--set", f"scenario.ticks={TICKS}",
        "--set", "scenario.setpoint_position=[{}, {}, {}]".format(*map(repr, SETPOINT)),
        "--set", f"mpc.yaw_rate_max={YAW_RATE_MAX}",
    ]
    for item in extra:
        command += ["--set", item]
    done = subprocess.run(command, capture_output=True, text=True)
    last = (done.stderr.strip().splitlines() or [""])[-1]
    return run_dir, done.returncode, last


def judge(run_dir):
    """(arrived, peak |r|/r_max, ticks not solved) from a run's trajectory.csv."""
    with open(os.path.join(run_dir, "trajectory.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    tail = rows[-TAIL_ROWS:]
    arrived = len(rows) == TICKS and all(
        math.hypot(float(t["x"]) - SETPOINT[0], float(t["y"]) - SETPOINT[1]) < 0.2
        and abs(math.remainder(float(t["psi"]) - SETPOINT[2], 2 * math.pi)) < 0.05
        for t in tail
    )
    peak = max(abs(float(t["r"])) for t in rows) / YAW_RATE_MAX
    unsolved = sum(t["status"] != "solved" for t in rows)
    return arrived, peak, unsolved


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="directory for the runs (created)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 1..S per cell (default 3)")
    parser.add_argument("--jobs", type=int, default=2, help="loops run side by side (default 2)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="an override for every run, as auvctl sim --set takes it; repeatable")
    args = parser.parse_args()
    if args.seeds < 1 or args.jobs < 1:
        parser.error("--seeds and --jobs must be at least 1")
    auvctl = os.environ.get("AUVCTL", "target/release/auvctl")
    if not os.access(auvctl, os.X_OK):
        sys.exit(f"envelope_probe: no auvctl at {auvctl}: run `cargo build --release` or set AUVCTL=path/to/auvctl")
    os.makedirs(args.out, exist_ok=True)
    jobs = [(s, n, nu, seed) for s in SCHEMES for n, nu in CELLS for seed in range(1, args.seeds + 1)]
    results = {}
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        futures = {pool.submit(run, auvctl, args.out, *job, args.set): job for job in jobs}
        for future in concurrent.futures.as_completed(futures):
            results[futures[future]] = future.result()
    bad_input = [r for r in results.values() if r[1] not in (0, 4)]
    if bad_input:
        run_dir, code, last = bad_input[0]
        sys.exit(f"envelope_probe: a run ended with exit {code}, neither done nor diverged ({run_dir}): {last}")
    print(f"overrides: {' '.join(args.set) or '(none)'}; {args.seeds} seeds per cell")
    print()
    print("| scheme | N | Nu | arrived | limit held | peak \\|r\\|/r_max median (max) | ticks not solved, median | diverged |")
    print("|---|---|---|---|---|---|---|---|")
    for s in SCHEMES:
        for n, nu in CELLS:
            runs = [results[(s, n, nu, seed)] for seed in range(1, args.seeds + 1)]
            judged = [judge(d) for d, code, _ in runs if code == 0]
            diverged = [str(seed) for seed, (_, code, _) in enumerate(runs, 1) if code == 4]
            arrived = sum(a for a, _, _ in judged)
            held = "—" if s == "lmpc" else str(sum(p <= 1.15 for _, p, _ in judged))
            peaks = [p for _, p, _ in judged]
            peak = f"{statistics.median(peaks):.2f} ({max(peaks):.2f})" if peaks else "—"
            unsolved = f"{statistics.median([u for _, _, u in judged]):.0f}" if judged else "—"
            print(f"| {s} | {n} | {nu} | {arrived}/{args.seeds} | {held} | {peak} | {unsolved} | "
                  f"{', '.join(diverged) or '0'} |")


if __name__ == "__main__":
    main()
