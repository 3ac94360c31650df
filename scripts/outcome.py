#!/usr/bin/env python3
"""Recompute a run's outcome from its trajectory.csv and config.toml alone.

    python3 scripts/outcome.py RUN_DIR [RUN_DIR ...]

prints one JSON object per run directory (one per line): the fields of `outcome` in the run's
summary.json (success, hold_ticks, position_error, heading_error, settle_time_s, overshoot_m,
saturation_fraction, runaway_tick, diverged), computed here without auvmpc's code, with the
same floating-point operations in the same order, so every number equals summary.json's to
the bit. The set-point reference only (scenario.reference = "setpoint"); a run that stopped
because it diverged also says so in summary.json (`diverged`), which this script reads for
that one fact. Standard library only (Python ≥ 3.11 for tomllib).

Definitions (README, "Outcome per run"): per row k the position error
e_p = sqrt((x - x_d)^2 + (y - y_d)^2) and heading error e_psi = |wrap(psi - psi_d)|, wrap to
(-pi, pi]; a row is within when e_p < experiment.success_position and e_psi <
experiment.success_heading. success: not diverged and each of the last
hold = max(1, round(success_hold / ts)) rows within. settle_time_s: the `t` of the first row
from which every row is within. overshoot_m: max(0, max_k (p(k) - p_d) . e) with e the unit
vector from the start to the set-point. saturation_fraction: the fraction of rows with some
tau_i equal to (or beyond) its bound. runaway: speed sqrt(u^2 + v^2) > 10 m/s or |r| > 10 rad/s.
"""

import csv
import json
import math
import sys
import tomllib
from pathlib import Path

RUNAWAY_SPEED = 10.0  # m/s
RUNAWAY_YAW_RATE = 10.0  # rad/s


def wrap(angle):
    """auvmpc's wrap_angle: rem_euclid(2*pi), then (pi, 2*pi) moved down by 2*pi."""
    tau = 2.0 * math.pi
    w = math.fmod(angle, tau)  # C fmod = Rust's %
    if w < 0.0:
        w += tau
    return w - tau if w > math.pi else w


def rust_max(a, b):
    """f64::max: the other operand when one is NaN."""
    if math.isnan(a):
        return b
    if math.isnan(b):
        return a
    return a if a >= b else b


def outcome(run):
    run = Path(run)
    config = tomllib.loads((run / "config.toml").read_text())
    scenario, experiment, plant = config["scenario"], config["experiment"], config["plant"]
    if scenario.get("reference", "setpoint") != "setpoint":
        raise SystemExit(f"{run}: outcome.py recomputes set-point runs only")
    goal = scenario["setpoint_position"]
    start = scenario["initial_position"]
    with open(run / "trajectory.csv", newline="") as f:
        rows = list(csv.DictReader(f))

    def errors(row):
        dx, dy = float(row["x"]) - goal[0], float(row["y"]) - goal[1]
        return math.sqrt(dx * dx + dy * dy), abs(wrap(float(row["psi"]) - goal[2]))

    def within(row):
        p, h = errors(row)
        return p < experiment["success_position"] and h < experiment["success_heading"]

    # f64::round: half away from zero (Python's round() is half to even).
    hold = max(1, math.floor(experiment["success_hold"] / scenario["ts"] + 0.5))
    names = ["x", "y", "psi", "u", "v", "r", "xhat", "yhat", "psihat", "uhat", "vhat", "rhat"]
    finite = all(math.isfinite(float(row[n])) for row in rows for n in names)
    runaway = None
    for row in rows:
        u, v, r = float(row["u"]), float(row["v"]), float(row["r"])
        if math.sqrt(u * u + v * v) > RUNAWAY_SPEED or abs(r) > RUNAWAY_YAW_RATE:
            runaway = int(row["tick"])
            break
    summary = json.loads((run / "summary.json").read_text())
    stopped = summary.get("diverged") is not None
    diverged = not finite or runaway is not None or stopped

    last_out = max((i for i, row in enumerate(rows) if not within(row)), default=-1)
    settle = float(rows[last_out + 1]["t"]) if last_out + 1 < len(rows) else None
    position, heading = errors(rows[-1]) if rows else (math.nan, math.nan)

    dx, dy = goal[0] - start[0], goal[1] - start[1]
    distance = math.sqrt(dx * dx + dy * dy)
    overshoot = None
    if distance != 0.0:
        ex, ey = dx / distance, dy / distance
        overshoot = 0.0
        for row in rows:
            passed = (float(row["x"]) - goal[0]) * ex + (float(row["y"]) - goal[1]) * ey
            overshoot = rust_max(overshoot, passed)

    low, high = plant["tau_min"], plant["tau_max"]
    taus = ["tau_x", "tau_y", "tau_n"]
    saturated = sum(1 for row in rows if any(float(row[t]) <= low[i] or float(row[t]) >= high[i] for i, t in enumerate(taus)))
    window = rows[max(0, len(rows) - hold):]
    return {
        "success": (not diverged) and bool(rows) and all(within(row) for row in window),
        "hold_ticks": hold,
        "position_error": position,
        "heading_error": heading,
        "settle_time_s": settle,
        "overshoot_m": overshoot,
        "saturation_fraction": saturated / max(1, len(rows)),
        "runaway_tick": runaway,
        "diverged": diverged,
    }


def main(argv):
    if len(argv) < 2 or argv[1] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if len(argv) >= 2 else 2
    for run in argv[1:]:
        print(json.dumps(outcome(run)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
