#!/usr/bin/env python3
"""Runs a command (an `auvctl run`) and prints the CPU its child processes used per second of
wall time, in % of one core, each and together, in steady state.

Usage: cpu_of_run.py [--skip S] -- COMMAND...

It samples the command's children every 20 ms (their parent from /proc/<pid>/stat, their CPU
time in nanoseconds from /proc/<pid>/schedstat: utime + stime in clock ticks is too coarse) and reports
the CPU used between the first sample taken --skip seconds after a child appeared (start-up
excluded) and the last sample before it exited (shutdown excluded). Output, one line:
`auv-plant 1.23 auv-estimator 0.45 auv-controller-1 0.40 total 2.08` (percent of one core).
The command's stdout goes to /dev/null; its exit code is this script's.
"""
import os
import subprocess
import sys
import time

def children(ppid):
    """(pid, name, cpu seconds) of the live children of ppid."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        # The name is in parentheses and may hold spaces; the fields after it are fixed.
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[1]) != ppid:
            continue
        try:
            with open(f"/proc/{entry}/schedstat") as f:
                on_cpu_ns = int(f.read().split()[0])
        except OSError:
            continue
        out.append((int(entry), name, on_cpu_ns / 1e9))
    return out


def main():
    args = sys.argv[1:]
    skip = 1.0
    if args[:1] == ["--skip"]:
        skip, args = float(args[1]), args[2:]
    if args[:1] == ["--"]:
        args = args[1:]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL)
    seen = {}  # pid -> [name, first appearance, first (t, cpu) after skip, last (t, cpu)]
    while proc.poll() is None:
        now = time.monotonic()
        for pid, name, cpu in children(proc.pid):
            s = seen.setdefault(pid, [name, now, None, None])
            if now - s[1] >= skip:
                if s[2] is None:
                    s[2] = (now, cpu)
                s[3] = (now, cpu)
        time.sleep(0.02)
    parts, total = [], 0.0
    for name, _, first, last in seen.values():
        if first is None or last is None or last[0] <= first[0]:
            continue
        pct = 100.0 * (last[1] - first[1]) / (last[0] - first[0])
        total += pct
        parts.append(f"{name} {pct:.2f}")
    print(" ".join(parts + [f"total {total:.2f}"]))
    sys.exit(proc.returncode)


if __name__ == "__main__":
    main()
