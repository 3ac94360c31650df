#!/usr/bin/env python3
"""An independent reference for NMPC: re-solves the problems `auvctl sim --dump-nmpc` recorded
with CasADi + IPOPT and compares each tick's cost with ours.

    python scripts/nmpc_reference.py DUMP.jsonl [DUMP.jsonl ...] [--json OUT.json]
                                     [--tolerance 1e-6] [--strict] [--every K] [--first K]

Each record (one JSON line per tick; the README's *Running a closed loop* lists the keys) is
rebuilt here from the equations alone, without auvmpc's code:

    x = (x, y, ψ, u, v, r),  η̇ = R(ψ)ν,  M ν̇ + C(ν)ν + Dν = u + Γ(ψ)d̂
    C(ν) = [[0, 0, −(m22 v + m23 r)], [0, 0, m11 u], [m22 v + m23 r, −m11 u, 0]]
    Γ(ψ)d̂ = (cos ψ d_X + sin ψ d_Y, −sin ψ d_X + cos ψ d_Y, d_N)
    x_0 = x̂,  x_{i+1} = RK4 (`substeps` steps of Ts/substeps) with u_i held over the interval
    u_i = U_{min(i, Nu−1)}  or, pre-stabilized,  u_i = sat(U_{min(i, Nu−1)} − K(x_i − x̂))
    Φ = Σ_{i=1..N} Σ_c Q_c (x_i − x_ref,i)_c² + Σ_{j<Nu} Σ_c R_c (u_j − u_{j−1})_c²
        + Σ_{i=1..N} (ρ₁ s_i + ρ₂ s_i²) [+ ‖(x_N − x_s, u_{N−1} − u_s)‖²_P]
    s_i ≥ 0,  |r_i + b| ≤ r_max + s_i   (hard: s_i = 0),   lower ≤ U_j ≤ upper

(the rate rows pre-stabilized weigh the predicted inputs u_j, j < Nu; u_{−1} = u(k−1)). At the
optimum s_i = max(0, |r_i + b| − r_max), so Φ is our merit with its exact penalty.

Per tick it
  1. evaluates this Φ at our recorded U* and compares it with our recorded Φ(U*): they must
     agree to rounding (`check`; ~1e-13 relative, bound 1e-10 for points on the penalty's kink),
     which shows the two implementations compute the same function — the prerequisite for
     comparing minima;
  2. solves with IPOPT (tol 1e-10, exact Hessian) from zero, from our warm start U⁰ and from
     our U*, and takes the best Φ (evaluated by the same function at IPOPT's U clamped into the
     box, with the slacks at their optimum);
  3. reports (Φ_ours − Φ_ipopt) / max(1, Φ_ipopt) and lists the ticks where ours is worse than
     the tolerance (default 1e-6), with our status, and the ticks a safeguard acted on; the JSON
     carries IPOPT's best U per tick (`ipopt_solution`), so that our own merit can be evaluated
     there (tests/nmpc_reference.rs does).

`--self-test` checks the terminal term (which no record carries yet) on the first record
instead. Prints a summary and writes it as JSON with --json. Exits 1 if the check of 1. fails on any
tick (the reimplementation disagrees with the record), or with --strict if any tick is worse
than the tolerance; 2 on bad input.
"""

import argparse
import json
import math
import sys
import time

import casadi as ca
import numpy as np

# Rounding only: ~1e-13 relative; up to ~1e-11 where U* sits on the penalty's kink, where
# ρ₁ = 1e7 makes Φ steep (tests/nmpc_reference.rs measures and justifies it).
CHECK_TOLERANCE = 1e-10


def structure(rec):
    """What shapes the NLP's graph: problems of one structure share one IPOPT instance."""
    return (
        rec["horizon"],
        rec["control_horizon"],
        rec["substeps"],
        rec["prestabilized"] is not None,
        bool(rec["yaw_rate_hard"]),
        rec.get("terminal") is not None,
    )


class Problem:
    """The NLP of one structure, every tick's data a parameter vector p."""

    def __init__(self, key):
        n, nu, substeps, fed_back, hard, terminal = key
        self.n, self.nu, self.fed_back, self.hard, self.terminal = n, nu, fed_back, hard, terminal
        sizes = [
            ("ts", 1), ("xhat", 6), ("refs", 6 * n), ("uprev", 3), ("bias", 1), ("rmax", 1),
            ("rho1", 1), ("rho2", 1), ("q", 6), ("r", 3), ("m", 9), ("minv", 9), ("d", 9),
            ("dist", 3), ("k", 18), ("satlo", 3), ("sathi", 3), ("p", 81), ("xs", 6), ("us", 3),
        ]
        self.slices, at = {}, 0
        for name, size in sizes:
            self.slices[name] = slice(at, at + size)
            at += size
        p = ca.SX.sym("p", at)
        get = lambda name: p[self.slices[name]]
        ts, xhat, refs, uprev = get("ts"), get("xhat"), get("refs"), get("uprev")
        bias, rmax, rho1, rho2 = get("bias"), get("rmax"), get("rho1"), get("rho2")
        q, rw = get("q"), get("r")
        m = ca.reshape(get("m"), 3, 3).T  # row-major in p
        minv = ca.reshape(get("minv"), 3, 3).T
        dmat = ca.reshape(get("d"), 3, 3).T
        dist = get("dist")
        gain = ca.reshape(get("k"), 6, 3).T  # 3×6
        satlo, sathi = get("satlo"), get("sathi")

        u_dec = ca.SX.sym("U", 3 * nu)
        s = ca.SX.sym("s", n)

        def f(x, tau):
            psi, nu_b = x[2], x[3:6]
            c, sn = ca.cos(psi), ca.sin(psi)
            uu, vv, rr = nu_b[0], nu_b[1], nu_b[2]
            a = m[1, 1] * vv + m[1, 2] * rr
            coriolis = ca.vertcat(
                ca.horzcat(0, 0, -a), ca.horzcat(0, 0, m[0, 0] * uu), ca.horzcat(a, -m[0, 0] * uu, 0)
            )
            gamma_d = ca.vertcat(c * dist[0] + sn * dist[1], -sn * dist[0] + c * dist[1], dist[2])
            nudot = ca.mtimes(minv, tau + gamma_d - ca.mtimes(coriolis, nu_b) - ca.mtimes(dmat, nu_b))
            etadot = ca.vertcat(c * uu - sn * vv, sn * uu + c * vv, rr)
            return ca.vertcat(etadot, nudot)

        def rk4(x, tau):
            h = ts / substeps
            for _ in range(substeps):
                k1 = f(x, tau)
                k2 = f(x + h / 2 * k1, tau)
                k3 = f(x + h / 2 * k2, tau)
                k4 = f(x + h * k3, tau)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return x

        def stage_input(block, x):
            if fed_back:
                return ca.fmin(ca.fmax(block - ca.mtimes(gain, x - xhat), satlo), sathi)
            return block

        def blocks(u):
            return [u[3 * min(i, nu - 1): 3 * min(i, nu - 1) + 3] for i in range(n)]

        def cost_of(states, inputs):
            """The tracking, rate and terminal terms of x_1..x_N and u_0..u_{N−1}."""
            tracking = 0
            for i in range(n):
                e = states[i] - refs[6 * i: 6 * i + 6]
                tracking += ca.dot(q, e * e)
            rate = 0
            for j in range(nu):
                du = inputs[j] - (uprev if j == 0 else inputs[j - 1])
                rate += ca.dot(rw, du * du)
            cost = tracking + rate
            if terminal:
                z = ca.vertcat(states[-1] - get("xs"), inputs[-1] - get("us"))
                cost += ca.mtimes([z.T, ca.reshape(get("p"), 9, 9).T, z])
            return cost

        # Single shooting: Φ(U) itself, the function compared with our recorded merit.
        x, states, inputs = xhat, [], []
        for block in blocks(u_dec):
            ui = stage_input(block, x)
            x = rk4(x, ui)
            inputs.append(ui)
            states.append(x)
        g = ca.vertcat(*[xi[5] + bias for xi in states])
        excess = ca.fmax(0, ca.fabs(g) - rmax)
        penalty_at_optimum = ca.sum1(rho1 * excess + rho2 * excess * excess)
        self.merit = ca.Function("merit", [u_dec, p], [cost_of(states, inputs) + penalty_at_optimum])
        self.limited = ca.Function("limited", [u_dec, p], [g])
        self.rollout = ca.Function("rollout", [u_dec, p], [ca.vertcat(*states)])

        # The NLP in multiple shooting (the states x_1..x_N as variables, the dynamics as
        # equality rows): the same minimum, with a sparse Hessian IPOPT evaluates fast.
        xs_dec = ca.SX.sym("X", 6 * n)
        states = [xs_dec[6 * i: 6 * i + 6] for i in range(n)]
        previous, inputs, dynamics = xhat, [], []
        for i, block in enumerate(blocks(u_dec)):
            ui = stage_input(block, previous)
            dynamics.append(rk4(previous, ui) - states[i])
            inputs.append(ui)
            previous = states[i]
        g_ms = ca.vertcat(*[xi[5] + bias for xi in states])
        cost = cost_of(states, inputs)
        options = {
            "ipopt.tol": 1e-10,
            "ipopt.max_iter": 3000,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.bound_relax_factor": 0.0,
            "print_time": False,
            # A trial point whose rollout overflows is rejected by IPOPT's line search; CasADi
            # need not say so.
            "show_eval_warnings": False,
        }
        variables = [u_dec, xs_dec]
        rows = [ca.vertcat(*dynamics)]
        if hard:
            rows.append(g_ms)  # −r_max ≤ g_i ≤ r_max
        else:
            # g_i − s_i ≤ r_max and g_i + s_i ≥ −r_max, s_i ≥ 0.
            variables.append(s)
            rows += [g_ms - s - rmax, g_ms + s + rmax]
            cost = cost + ca.sum1(rho1 * s + rho2 * s * s)
        nlp = {"x": ca.vertcat(*variables), "p": p, "f": cost, "g": ca.vertcat(*rows)}
        self.solver = ca.nlpsol("nmpc", "ipopt", nlp, options)

    def parameters(self, rec):
        n = self.n
        p = np.zeros(self.slices["us"].stop)
        put = lambda name, value: p.__setitem__(self.slices[name], np.asarray(value, dtype=float).ravel())
        mass = np.asarray(rec["mass"], dtype=float)
        put("ts", rec["ts"])
        put("xhat", rec["estimate"])
        refs = np.asarray(rec["references"], dtype=float)
        if refs.shape != (n, 6):
            raise ValueError(f"tick {rec['tick']}: {refs.shape[0]} references for N = {n}")
        put("refs", refs)
        put("uprev", rec["applied_previous"])
        put("bias", rec["yaw_rate_bias"])
        put("rmax", rec["yaw_rate_max"])
        put("rho1", rec["yaw_rate_l1_penalty"])
        put("rho2", rec["yaw_rate_penalty"])
        put("q", rec["state_weight"])
        put("r", rec["input_rate_weight"])
        put("m", mass)
        put("minv", np.linalg.inv(mass))
        put("d", rec["damping"])
        put("dist", rec["disturbance"])
        feedback = rec["prestabilized"]
        if feedback is not None:
            put("k", feedback["gain"])
            put("satlo", feedback["saturation_lower"])
            put("sathi", feedback["saturation_upper"])
        terminal = rec.get("terminal")
        if terminal is not None:
            put("p", terminal["weight"])
            put("xs", terminal["state"])
            put("us", terminal["input"])
        return p

    def bounds(self, rec):
        lo = np.tile(np.asarray(rec["lower"], dtype=float), self.nu)
        hi = np.tile(np.asarray(rec["upper"], dtype=float), self.nu)
        return lo, hi

    def evaluate(self, u, p):
        return float(self.merit(u, p))

    def solve(self, u0, p, rec):
        """IPOPT from U⁰ (clamped into the box; the states from its rollout, the slacks at
        their optimum): Φ at its result (clamped into the box), the result, IPOPT's status."""
        lo, hi = self.bounds(rec)
        u0 = np.clip(np.asarray(u0, dtype=float), lo, hi)
        rmax = rec["yaw_rate_max"]
        n, inf = self.n, np.inf
        x0 = np.asarray(self.rollout(u0, p)).ravel()
        if not np.all(np.isfinite(x0)):
            return math.inf, u0, "start_not_finite"
        start = [u0, x0]
        lbx = [lo, np.full(6 * n, -inf)]
        ubx = [hi, np.full(6 * n, inf)]
        lbg = [np.zeros(6 * n)]
        ubg = [np.zeros(6 * n)]
        if self.hard:
            lbg.append(np.full(n, -rmax))
            ubg.append(np.full(n, rmax))
        else:
            g0 = np.asarray(self.limited(u0, p)).ravel()
            start.append(np.maximum(0.0, np.abs(g0) - rmax))
            lbx.append(np.zeros(n))
            ubx.append(np.full(n, inf))
            lbg += [np.full(n, -inf), np.zeros(n)]
            ubg += [np.zeros(n), np.full(n, inf)]
        cat = np.concatenate
        result = self.solver(x0=cat(start), p=p, lbx=cat(lbx), ubx=cat(ubx), lbg=cat(lbg), ubg=cat(ubg))
        u = np.clip(np.asarray(result["x"]).ravel()[: 3 * self.nu], lo, hi)
        status = self.solver.stats()["return_status"]
        value = self.evaluate(u, p)
        if self.hard:
            g = np.asarray(self.limited(u, p)).ravel()
            if np.max(np.abs(g)) > rmax * (1 + 1e-9) + 1e-12:
                value = math.inf  # infeasible for the hard problem: not a candidate
        return value, u, status


def self_test(rec):
    """The terminal term, which no record carries yet: Φ with ‖(x_N − x_s, u_{N−1} − u_s)‖²_P
    added must equal Φ without it plus that term computed here with numpy from the rollout."""
    plain = dict(rec, terminal=None)
    base = Problem(structure(plain))
    u = np.asarray(rec["solution"], dtype=float)
    phi = base.evaluate(u, base.parameters(plain))
    rng = np.random.default_rng(7)
    a = rng.standard_normal((9, 9))
    terminal = {"weight": (a @ a.T).tolist(), "state": rng.standard_normal(6).tolist(), "input": rng.standard_normal(3).tolist()}
    with_terminal = dict(rec, terminal=terminal)
    problem = Problem(structure(with_terminal))
    p = problem.parameters(with_terminal)
    x_n = np.asarray(problem.rollout(u, p)).ravel()[-6:]
    nu = rec["control_horizon"]
    u_last = u[3 * (nu - 1): 3 * nu]
    if rec["prestabilized"] is not None:
        raise ValueError("--self-test takes a record with held inputs")
    z = np.concatenate([x_n - terminal["state"], u_last - terminal["input"]])
    expected = float(phi + z @ np.asarray(terminal["weight"]) @ z)
    got = problem.evaluate(u, p)
    error = abs(got - expected) / max(1.0, abs(expected))
    print(f"nmpc_reference: self-test of the terminal term: Φ {got!r}, expected {expected!r}, relative {error:.1e}")
    return error <= CHECK_TOLERANCE


def finite_or_none(value):
    """JSON has no NaN or infinity: they are written as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_or_none(v) for v in value]
    return value


def load(paths):
    records = []
    for path in paths:
        with open(path) as f:
            for line_number, line in enumerate(f, 1):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError as e:
                    raise ValueError(f"{path}:{line_number}: not JSON: {e}") from e
                rec["_source"] = f"{path}:{line_number}"
                records.append(rec)
    return records


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dumps", nargs="+", help="--dump-nmpc files")
    ap.add_argument("--json", help="write the summary (and every tick) as JSON here")
    ap.add_argument("--tolerance", type=float, default=1e-6, help="relative cost tolerance [1e-6]")
    ap.add_argument("--strict", action="store_true", help="exit 1 if any tick is worse than the tolerance")
    ap.add_argument("--every", type=int, default=1, help="take every K-th tick of each file [1]")
    ap.add_argument("--first", type=int, default=0, help="take only each file's first K ticks [all]")
    ap.add_argument("--self-test", action="store_true", help="check the terminal term on the first record, then stop")
    args = ap.parse_args()
    try:
        records = load(args.dumps)
    except (OSError, ValueError) as e:
        print(f"nmpc_reference: {e}", file=sys.stderr)
        return 2
    if args.self_test:
        return 0 if records and self_test(records[0]) else 1
    chosen = []
    per_file = {}
    for rec in records:
        path = rec["_source"].rsplit(":", 1)[0]
        index = per_file.get(path, 0)
        per_file[path] = index + 1
        if (args.first == 0 or index < args.first) and index % max(1, args.every) == 0:
            chosen.append(rec)

    started = time.monotonic()
    problems = {}
    ticks = []
    for rec in chosen:
        key = structure(rec)
        if key not in problems:
            problems[key] = Problem(key)
        problem = problems[key]
        p = problem.parameters(rec)
        ours = math.nan if rec["merit"] is None else float(rec["merit"])
        recomputed = problem.evaluate(np.asarray(rec["solution"], dtype=float), p)
        check = abs(recomputed - ours) / max(1.0, abs(ours))
        n_dec = 3 * problem.nu
        starts = {
            "zero": np.zeros(n_dec),
            "warm_start": np.asarray(rec["warm_start"], dtype=float),
            "ours": np.asarray(rec["solution"], dtype=float),
        }
        best = (math.inf, None, None, None)
        statuses = {}
        values = {}
        solved = []
        for name, u0 in starts.items():
            same = next((r for start, r in solved if np.array_equal(start, u0)), None)
            value, u, status = same if same is not None else problem.solve(u0, p, rec)
            solved.append((u0, (value, u, status)))
            statuses[name] = status
            values[name] = value
            if value < best[0]:
                best = (value, u, status, name)
        ipopt, ipopt_u, ipopt_status, start = best
        relative = (ours - ipopt) / max(1.0, ipopt) if math.isfinite(ipopt) else math.nan
        ticks.append(
            {
                "source": rec["_source"],
                "tick": rec["tick"],
                "method": rec.get("method"),
                "status": rec["status"],
                "iterations": rec["iterations"],
                "safeguard": rec.get("safeguard"),
                "merit": ours,
                "recomputed": recomputed,
                "check": check,
                "ipopt": ipopt,
                "ipopt_start": start,
                "ipopt_solution": None if ipopt_u is None else [float(v) for v in ipopt_u],
                "ipopt_status": ipopt_status,
                "ipopt_statuses": statuses,
                "relative": relative,
                # IPOPT started from our solution: what it improves there is our solution's
                # own distance from the local minimum it sits in.
                "relative_from_ours": (ours - values["ours"]) / max(1.0, values["ours"])
                if math.isfinite(values["ours"])
                else None,
            }
        )
    seconds = time.monotonic() - started

    no_reference = [t for t in ticks if not math.isfinite(t["ipopt"])]
    worse = [t for t in ticks if math.isfinite(t["ipopt"]) and not (t["relative"] <= args.tolerance)]
    better = [t for t in ticks if t["relative"] < -args.tolerance]
    failed_check = [t for t in ticks if not (t["check"] <= CHECK_TOLERANCE)]
    safeguard = [t for t in ticks if t["safeguard"]]
    not_solved = [t for t in ticks if t["status"] != "solved"]
    finite = [t["relative"] for t in ticks if math.isfinite(t["relative"])]
    summary = {
        "ticks": len(ticks),
        "tolerance": args.tolerance,
        "check_tolerance": CHECK_TOLERANCE,
        "max_check": max((t["check"] for t in ticks), default=0.0),
        "failed_check": len(failed_check),
        "worse": len(worse),
        "better": len(better),
        "max_relative": max(finite, default=0.0),
        "min_relative": min(finite, default=0.0),
        "no_reference": len(no_reference),
        "no_reference_ticks": [f"{t['source']} tick {t['tick']}" for t in no_reference],
        "not_solved": len(not_solved),
        "not_solved_worse": sum(1 for t in worse if t["status"] != "solved"),
        "safeguard": len(safeguard),
        "safeguard_ticks": [f"{t['source']} tick {t['tick']}" for t in safeguard],
        "safeguard_reported": any(t["safeguard"] is not None for t in ticks),
        "seconds": seconds,
        "worse_ticks": [
            {k: t[k] for k in ("source", "tick", "status", "iterations", "merit", "ipopt", "relative", "ipopt_start")}
            for t in worse
        ],
        "per_tick": ticks,
    }
    print(
        f"nmpc_reference: {len(ticks)} ticks from {len(args.dumps)} files, {len(problems)} NLP structures, "
        f"{seconds:.1f} s (CasADi {ca.__version__}, IPOPT tol 1e-10)"
    )
    print(
        f"  check Φ(U*) ours vs this reimplementation: max relative difference {summary['max_check']:.2e} "
        f"(tolerance {CHECK_TOLERANCE:.0e}; {len(failed_check)} ticks over)"
    )
    print(
        f"  (Φ_ours − Φ_ipopt)/max(1, Φ_ipopt): max {summary['max_relative']:.3e}, min {summary['min_relative']:.3e}; "
        f"{len(worse)} ticks worse than {args.tolerance:.0e} ({summary['not_solved_worse']} of them not solved), "
        f"{len(better)} better; {len(not_solved)} ticks not solved"
    )
    if no_reference:
        print(
            f"  no reference: IPOPT found no feasible point (hard limits) on {len(no_reference)} ticks"
            + "".join(f"\n    {s}" for s in summary["no_reference_ticks"])
        )
    if summary["safeguard_reported"]:
        print(f"  safeguard acted on {len(safeguard)} ticks" + "".join(f"\n    {s}" for s in summary["safeguard_ticks"]))
    else:
        print("  safeguard: not reported by this method (null in every record)")
    for t in sorted(worse, key=lambda t: -t["relative"] if math.isfinite(t["relative"]) else -math.inf):
        print(
            f"  worse: {t['source']} tick {t['tick']}: ours {t['merit']:.10g} ({t['status']}, {t['iterations']} it), "
            f"IPOPT {t['ipopt']:.10g} (from {t['ipopt_start']}), relative {t['relative']:.3e}"
        )
    for t in failed_check:
        print(f"  CHECK FAILED: {t['source']} tick {t['tick']}: recorded {t['merit']!r}, recomputed {t['recomputed']!r}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(finite_or_none(summary), f, indent=1)
            f.write("\n")
    if failed_check:
        return 1
    if args.strict and worse:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
