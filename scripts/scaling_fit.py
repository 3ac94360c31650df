#!/usr/bin/env python3
"""Per-tick cost against the horizon: reads the output of
`cargo bench --bench controllers -- scaling` (divan's table) on stdin, prints a markdown table
of the medians with each scheme's fitted growth exponent (least-squares slope of log t against
log N over N = 20, 50, 100 at fixed Nu), and writes a log-log SVG figure to the path given as
the first argument (default docs/scaling.svg). Plain Python, no third-party packages."""

import math
import re
import sys

UNITS = {"ns": 1e-3, "µs": 1.0, "us": 1.0, "ms": 1e3, "s": 1e6}


def parse(lines):
    """{(scheme, N, Nu): median µs} from divan's tree (columns: fastest, slowest, median, mean)."""
    medians, scheme = {}, None
    for line in lines:
        m = re.search(r"[├╰]─ (lmpc|nmpc|rnn|qp)\s", line)
        if m:
            scheme = m.group(1)
            continue
        m = re.search(r"N(\d+)_Nu(\d+)\s+(.*)$", line)
        if m and scheme:
            cells = [c.strip() for c in m.group(3).split("│")]
            value, unit = cells[2].split()
            medians[(scheme, int(m.group(1)), int(m.group(2)))] = float(value) * UNITS[unit]
    return medians


def slope(points):
    xs = [math.log(n) for n, _ in points]
    ys = [math.log(t) for _, t in points]
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)


def svg(medians, path):
    w, h, left, bottom, top, right = 640, 420, 70, 50, 20, 150
    ns = sorted({n for _, n, _ in medians})
    ts = [t for t in medians.values()]
    lx0, lx1 = math.log10(min(ns)), math.log10(max(ns))
    ly0, ly1 = math.floor(math.log10(min(ts))), math.ceil(math.log10(max(ts)))
    X = lambda n: left + (math.log10(n) - lx0) / (lx1 - lx0) * (w - left - right)
    Y = lambda t: h - bottom - (math.log10(t) - ly0) / (ly1 - ly0) * (h - bottom - top)
    colors = {"lmpc": "#1f77b4", "qp": "#2ca02c", "rnn": "#d62728", "nmpc": "#9467bd"}
    dashes = {1: "", 3: "6,3", 10: "2,2"}
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="11">',
           f'<rect width="{w}" height="{h}" fill="white"/>',
           f'<text x="{w / 2}" y="14" text-anchor="middle" font-size="13">Per-tick cost against the horizon N, medians of cargo bench (log–log)</text>',
           f'<text x="14" y="{(top + h - bottom) / 2}" text-anchor="middle" transform="rotate(270, 14, {(top + h - bottom) / 2})">per-tick compute [µs]</text>']
    for e in range(ly0, ly1 + 1):
        y = Y(10 ** e)
        out.append(f'<line x1="{left}" y1="{y:.1f}" x2="{w - right}" y2="{y:.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">1e{e} µs</text>')
    for n in ns:
        x = X(n)
        out.append(f'<line x1="{x:.1f}" y1="{top}" x2="{x:.1f}" y2="{h - bottom}" stroke="#ddd"/>')
        out.append(f'<text x="{x:.1f}" y="{h - bottom + 16}" text-anchor="middle">{n}</text>')
    out.append(f'<text x="{(left + w - right) / 2}" y="{h - 12}" text-anchor="middle">prediction horizon N (log)</text>')
    legend_y = top + 10
    for scheme, color in colors.items():
        for nu, dash in dashes.items():
            pts = sorted((n, t) for (s, n, u), t in medians.items() if s == scheme and u == nu)
            if len(pts) < 2:
                continue
            d = " ".join(f"{X(n):.1f},{Y(t):.1f}" for n, t in pts)
            out.append(f'<polyline points="{d}" fill="none" stroke="{color}" stroke-width="1.6" stroke-dasharray="{dash}"/>')
            out.append(f'<line x1="{w - right + 10}" y1="{legend_y}" x2="{w - right + 40}" y2="{legend_y}" stroke="{color}" stroke-width="1.6" stroke-dasharray="{dash}"/>')
            out.append(f'<text x="{w - right + 46}" y="{legend_y + 4}">{scheme} Nu={nu}</text>')
            legend_y += 15
    out.append("</svg>")
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")


def main():
    medians = parse(sys.stdin)
    path = sys.argv[1] if len(sys.argv) > 1 else "docs/scaling.svg"
    ns = sorted({n for _, n, _ in medians})
    print("| scheme | Nu | " + " | ".join(f"N = {n}" for n in ns) + " | exponent (N = 20…100) |")
    print("|---|---|" + "---|" * len(ns) + "---|")
    for scheme in ["lmpc", "rnn", "qp", "nmpc"]:
        for nu in [1, 3, 10]:
            row = [medians.get((scheme, n, nu)) for n in ns]
            fit = [(n, medians[(scheme, n, nu)]) for n in ns if n >= 20 and (scheme, n, nu) in medians]
            cells = " | ".join("–" if t is None else f"{t:.3g} µs" for t in row)
            print(f"| {scheme} | {nu} | {cells} | {slope(fit):.2f} |" if len(fit) >= 2 else f"| {scheme} | {nu} | {cells} | – |")
    svg(medians, path)


if __name__ == "__main__":
    main()
