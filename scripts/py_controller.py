#!/usr/bin/env python3
"""A controller process in Python that joins a running auvmpc loop as a standby.

    py_controller.py --run DIR --id N [--scheme lmpc] [--generation G] [--timeout S] [--quiet]
    py_controller.py --run DIR --id N --scheme custom --controller FILE.py:CLASS ...

Subscribes to `auv/estimate`, answers every estimate with a command on `auv/command`
(user header: controller id N, generation G), publishes its heartbeat on `auv/status` (as a
Rust `auv-controller` does, so the supervisor lists it in `auvctl controllers`, can swap to
it with `auvctl swap DIR --to N` and fails over from it when it dies), and records its
compute and solver times as HdrHistogram interval logs in DIR/latency/controller-N.compute.hlog
and .solve.hlog, which `auvctl report DIR` reads beside the Rust ones (auvctl writes their .hgrm
from them, as for every latency file: one writer of the percentile table).

The controller is the README's linear MPC ("successive": the affine Taylor model at
(x̂(k), u(k−1)), relinearized every tick) in closed form with numpy:
    X_free: x_{i+1} = x̂ + A_d (x_i − x̂) + d,   G: step-response blocks S_{i−l} = Σ_{j≤i−l} A_dʲ B_d,
    H = GᵀQ̄G + R̄,  g = GᵀQ̄(X_ref − X_free),  ΔU* = H⁻¹g (chapter eqs. 2.34, 3.20),
    τ(k) = sat(u(k−1) + Δu₀*),
the formulation of src/control/condensed.rs and src/control/linear_mpc.rs, from the run's
resolved configuration (DIR/config.toml). If the rollout leaves the model's kinetic bound or H
is not positive definite it holds u(k−1) (status 5, held); the Rust controller's fallback
chain (shifted plan, brake) is not reproduced.

With `--scheme custom` it runs a controller of one's own instead: CLASS from FILE.py, built
as CLASS(config) with the run's resolved configuration (a dict of DIR/config.toml) and asked
for τ(k) = obj.step(estimate, reference, applied_previous, disturbance) (numpy arrays of 6, 6,
3, 3 numbers; see scripts/pd_controller.py and the README). Its τ is saturated to
plant.tau_min/tau_max; a non-finite τ holds u(k−1) (status 5). Its commands carry scheme
code 254 (`custom`).

It exits on the supervisor's STOP, on SIGINT/SIGTERM, or when `auvctl run` no longer holds
the run directory's lock (the loop ended without a STOP), and logs why.

Exit codes: 0 stopped as asked; 1 an iceoryx2 or file error; 2 bad arguments, run directory
or configuration; 130 interrupted before joining.

Needs: pip install iceoryx2==0.10.0 numpy hdrhistogram (scripts/test_py_controller.sh makes a
venv with them).
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import sys
import time
import tomllib
from pathlib import Path

from auvmpc_ipc import (  # the shared mirrors and domain lookup (scripts/auvmpc_ipc.py)
    COMMAND, ESTIMATE, LAYOUT_VERSION, QOS, STATUS, SUPERVISOR, Command, CommandHeader, Estimate,
    NodeStatus, Supervisor, UserError, close_ports, import_iceoryx2, open_topic, resolve_domain, script_main,
)

SCHEMES = {"lmpc": 0, "custom": 254}  # scheme name → Command.scheme code (plan.rs ControllerKind)
HELD = 5  # Command.status: τ(k−1) held
LATENCY_INTERVAL_S = 1.0  # as the Rust recorders (record/latency.rs)
MAX_LATENCY_NS = 10_000_000_000


def log(msg: str) -> None:
    print(f"py_controller: {msg}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------
# The controller: numerics only, no I/O (like src/control)
# ----------------------------------------------------------------------------------------
TAU = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """(−π, π], as src/model/state.rs wrap_angle (rem_euclid, then shift)."""
    w = math.fmod(a, TAU)
    if w < 0.0:
        w += TAU
    return w - TAU if w > math.pi else w


def reference_ahead(ref, t: float):
    """The reference t seconds on, its body velocity held (src/model/state.rs)."""
    u, v, r = ref[3], ref[4], ref[5]
    if u == 0.0 and v == 0.0 and r == 0.0:
        return ref.copy()
    psi = ref[2]
    s0, c0 = math.sin(psi), math.cos(psi)
    ahead = ref.copy()
    if abs(r * t) < 1e-9:
        ahead[0] += t * (u * c0 - v * s0)
        ahead[1] += t * (u * s0 + v * c0)
    else:
        s1, c1 = math.sin(psi + r * t), math.cos(psi + r * t)
        ahead[0] += (u * (s1 - s0) + v * (c1 - c0)) / r
        ahead[1] += (-u * (c1 - c0) + v * (s1 - s0)) / r
    ahead[2] = psi + r * t
    return ahead


def expm(a, np):
    """e^A by scaling and squaring with a degree-18 Taylor polynomial (‖A/2ˢ‖₁ ≤ 1/2, so the
    truncation error is below 1e-22 relative): for the ZOH discretization (Van Loan 1978)."""
    norm = np.abs(a).sum(axis=0).max()
    s = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = a / (2.0 ** s)
    term = np.eye(a.shape[0])
    out = term.copy()
    for k in range(1, 19):
        term = term @ x / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


class LinearMpc:
    """Linear MPC, `lmpc.model = "successive"`, for the resolved configuration `cfg`."""

    def __init__(self, cfg: dict, np):
        self.np = np
        try:
            sc, mo, mpc, pl = cfg["scenario"], cfg["model"], cfg["mpc"], cfg["plant"]
            self.ts = float(sc["ts"])
            self.moving = sc["reference"] != "setpoint"
            self.mass = [float(m) for m in mo["mass"]]
            self.damping = [float(d) for d in mo["damping"]]
            self.discretization = mo["discretization"]
            self.n = int(mpc["horizon"])
            self.nu = int(mpc["control_horizon"])
            self.q = np.array(mpc["state_weight"], dtype=float)
            self.r = np.array(mpc["input_rate_weight"], dtype=float)
            self.lower = np.array(pl["tau_min"], dtype=float)
            self.upper = np.array(pl["tau_max"], dtype=float)
            lmpc_model = cfg["lmpc"]["model"]
        except (KeyError, TypeError, ValueError) as e:
            raise UserError(f"the run's config.toml lacks or mistypes {e}: is it an auvmpc run?", 2) from None
        if lmpc_model != "successive":
            raise UserError(f'lmpc.model = "{lmpc_model}": this Python controller implements only '
                            '"successive" (the default); run the Rust lmpc for "fixed"', 2)
        if self.discretization not in ("euler", "zoh"):
            raise UserError(f"model.discretization = {self.discretization!r}: expected euler or zoh", 2)
        if not (1 <= self.nu <= self.n):
            raise UserError(f"mpc.control_horizon {self.nu} must be in 1..=mpc.horizon {self.n}", 2)
        self.b_c = np.zeros((6, 3))
        for i in range(3):
            self.b_c[3 + i, i] = 1.0 / self.mass[i]

    def _derivative_and_jacobian(self, x, tau, d):
        """f(x, τ) and ∂f/∂x of src/model/control_model.rs (eq. 3.19, disturbance Γ(ψ) d̂)."""
        np = self.np
        mu, mv, mr = self.mass
        du, dv, dr = self.damping
        u, v, r = x[3], x[4], x[5]
        s, c = math.sin(x[2]), math.cos(x[2])
        disturbed = any(di != 0.0 for di in d)
        t0, t1, t2 = tau
        if disturbed:
            t0, t1, t2 = t0 + (c * d[0] + s * d[1]), t1 + (-s * d[0] + c * d[1]), t2 + d[2]
        f = np.array([u * c - v * s, u * s + v * c, r,
                      (t0 + mv * v * r - du * u) / mu,
                      (t1 - mu * u * r - dv * v) / mv,
                      (t2 - (mv - mu) * u * v - dr * r) / mr])
        a = np.zeros((6, 6))
        a[0, 2], a[0, 3], a[0, 4] = -u * s - v * c, c, -s
        a[1, 2], a[1, 3], a[1, 4] = u * c - v * s, s, c
        a[2, 5] = 1.0
        a[3, 3], a[3, 4], a[3, 5] = -du / mu, mv * r / mu, mv * v / mu
        a[4, 3], a[4, 4], a[4, 5] = -mu * r / mv, -dv / mv, -mu * u / mv
        a[5, 3], a[5, 4], a[5, 5] = -(mv - mu) * v / mr, -(mv - mu) * u / mr, -dr / mr
        if disturbed:
            a[3, 2] = (-s * d[0] + c * d[1]) / mu
            a[4, 2] = (-c * d[0] - s * d[1]) / mv
        return f, a

    def _discretize(self, f0, a_c):
        np = self.np
        if self.discretization == "euler":
            return np.eye(6) + a_c * self.ts, self.b_c * self.ts, f0 * self.ts
        block = np.zeros((12, 12))
        block[:6, :6] = a_c * self.ts
        block[:6, 6:] = np.eye(6) * self.ts
        e = expm(block, np)
        gamma = e[:6, 6:]
        return e[:6, :6], gamma @ self.b_c, gamma @ f0

    def _kinetic_norm(self, x) -> float:
        return math.sqrt(sum(self.mass[i] * x[3 + i] * x[3 + i] for i in range(3)))

    def _rollout_bound(self, x, d) -> float:
        """1.5× the kinetic bound of src/model/control_model.rs."""
        gamma = min(self.damping[i] / self.mass[i] for i in range(3))
        tau_max = [max(abs(self.lower[i]), abs(self.upper[i])) for i in range(3)]
        if any(di != 0.0 for di in d):
            reach = [math.hypot(d[0], d[1]), math.hypot(d[0], d[1]), abs(d[2])]
            tau_max = [tau_max[i] + reach[i] for i in range(3)]
        force = math.sqrt(sum(tau_max[i] * tau_max[i] / self.mass[i] for i in range(3)))
        start = self._kinetic_norm(x)
        return 1.5 * (max(start, force / gamma) if gamma > 0.0 else math.inf)

    def step(self, xhat, reference, u_prev, d):
        """(τ(k), status, solve ns) for x̂(k), x_ref, u(k−1), d̂(k) (numpy arrays)."""
        np = self.np
        if not all(map(math.isfinite, [*xhat, *reference, *u_prev, *d])):
            return u_prev.copy(), HELD, 0
        n, nu = self.n, self.nu
        f0, a_c = self._derivative_and_jacobian(xhat, u_prev, d)
        a, b, offset = self._discretize(f0, a_c)
        # Step-response coefficients S_j = Σ_{i≤j} Aⁱ B and G's lower block-triangle.
        coeff = [b]
        impulse = b
        for _ in range(1, n):
            impulse = a @ impulse
            coeff.append(coeff[-1] + impulse)
        g = np.zeros((6 * n, 3 * nu))
        for i in range(n):
            for l in range(min(i + 1, nu)):
                g[6 * i:6 * i + 6, 3 * l:3 * l + 3] = coeff[i - l]
        # The free response and the tracking error against the reference near ψ̂.
        error = np.empty(6 * n)
        x = xhat.copy()
        bound = self._rollout_bound(xhat, d)
        for i in range(n):
            x = xhat + a @ (x - xhat) + offset
            if not self._kinetic_norm(x) <= bound:
                return u_prev.copy(), HELD, 0
            ref = reference_ahead(reference, (i + 1) * self.ts) if self.moving else reference.copy()
            ref[2] = xhat[2] + wrap_angle(ref[2] - xhat[2])
            error[6 * i:6 * i + 6] = ref - x
        qbar = np.tile(self.q, n)
        h = g.T @ (qbar[:, None] * g) + np.diag(np.tile(self.r, nu))
        grad = g.T @ (qbar * error)
        start = time.perf_counter_ns()  # the solver alone, as the Rust solve_ns
        try:
            lower = np.linalg.cholesky(h)
            moves = np.linalg.solve(lower.T, np.linalg.solve(lower, grad))
        except np.linalg.LinAlgError:
            return u_prev.copy(), HELD, time.perf_counter_ns() - start
        solve_ns = time.perf_counter_ns() - start
        if not np.all(np.isfinite(moves)):
            return u_prev.copy(), HELD, solve_ns
        return np.clip(u_prev + moves[:3], self.lower, self.upper), 0, solve_ns


class CustomController:
    """A controller of one's own (--controller FILE.py:CLASS) behind the interface of LinearMpc."""

    def __init__(self, spec: str, cfg: dict, np):
        import importlib.util
        path, _, name = spec.rpartition(":")
        if not path or not name:
            raise UserError(f"--controller {spec!r}: expected FILE.py:CLASS", 2)
        try:
            module_spec = importlib.util.spec_from_file_location(Path(path).stem, path)
            if module_spec is None or module_spec.loader is None:
                raise ImportError(f"not a Python file: {path}")
            module = importlib.util.module_from_spec(module_spec)
            module_spec.loader.exec_module(module)
            cls = getattr(module, name)
        except (OSError, ImportError, AttributeError, SyntaxError) as e:
            raise UserError(f"--controller {spec!r}: cannot load it: {e}", 2) from None
        self.np = np
        self.obj = cls(cfg)
        self.lower = np.array(cfg["plant"]["tau_min"], dtype=float)
        self.upper = np.array(cfg["plant"]["tau_max"], dtype=float)

    def step(self, xhat, reference, u_prev, d):
        np = self.np
        start = time.perf_counter_ns()
        tau = np.asarray(self.obj.step(xhat, reference, u_prev, d), dtype=float).reshape(3)
        solve_ns = time.perf_counter_ns() - start
        if not np.all(np.isfinite(tau)):
            return u_prev.copy(), HELD, solve_ns
        return np.clip(tau, self.lower, self.upper), 0, solve_ns


# ----------------------------------------------------------------------------------------
# Latency files (the Rust recorders' names and format, record/latency.rs)
# ----------------------------------------------------------------------------------------
class LatencyLog:
    """DIR/latency/<tag>.hlog (interval log, values in ns, V2 compressed, 1 s intervals). An
    existing log is continued. No .hgrm: auvctl writes it from the .hlog when the run ends (PyPI
    hdrhistogram prints another table than HdrHistogram's Java tools, which every .hgrm of a
    run is checked against)."""

    def __init__(self, directory: Path, tag: str):
        from hdrh.histogram import HdrHistogram
        self.make = lambda: HdrHistogram(1, MAX_LATENCY_NS, 3)
        self.hlog = directory / f"{tag}.hlog"
        self.total, self.interval = self.make(), self.make()
        now = time.time()
        self.start = now
        self.interval_start = now
        self.intervals = 0
        if self.hlog.exists() and self.hlog.stat().st_size > 0:
            for line in self.hlog.read_text().splitlines():
                if line.startswith("#[StartTime: "):
                    self.start = float(line.split()[1])
                elif line and line[0].isdigit():
                    self.total.decode_and_add(line.split(",")[3])
                    self.intervals += 1
            self.file = open(self.hlog, "a", encoding="ascii")
        else:
            self.file = open(self.hlog, "w", encoding="ascii")
            stamp = time.strftime("%a %b %d %H:%M:%S UTC %Y", time.gmtime(now))
            self.file.write(f"#[auvmpc latency `{tag}`: values in ns, written by py_controller.py]\n"
                            f"#[StartTime: {now:.3f} (seconds since epoch), {stamp}]\n"
                            f"#[BaseTime: {now:.3f} (seconds since epoch)]\n"
                            "#[MaxValueDivisor: 1000.0]\n"
                            '"StartTimestamp","Interval_Length","Interval_Max","Interval_Compressed_Histogram"\n')
            self.file.flush()

    def record(self, ns: int) -> None:
        v = min(max(ns, 1), MAX_LATENCY_NS)
        self.total.record_value(v)
        self.interval.record_value(v)

    def p99(self) -> int:
        return self.total.get_value_at_percentile(99.0) if self.total.get_total_count() else 0

    def roll_if_due(self) -> None:
        if time.time() - self.interval_start >= LATENCY_INTERVAL_S:
            self._close_interval(False)

    def _close_interval(self, even_empty: bool) -> None:
        now = time.time()
        started, self.interval_start = self.interval_start, now
        if self.interval.get_total_count() == 0 and not (even_empty and self.intervals == 0):
            return
        payload = self.interval.encode().decode("ascii")
        self.file.write(f"{started - self.start:.3f},{now - started:.3f},"
                        f"{self.interval.get_max_value() / 1000.0:.3f},{payload}\n")
        self.file.flush()
        self.intervals += 1
        self.interval = self.make()

    def flush(self) -> None:
        self._close_interval(True)

    def close(self) -> None:
        self.flush()
        self.file.close()


# ----------------------------------------------------------------------------------------
# The process
# ----------------------------------------------------------------------------------------
class Ports:
    """The node `py-controller-<id>` with the four topics a controller uses."""

    def __init__(self, iox2, prefix: str, root: str, node_name: str, deadline: float):
        self.iox2 = iox2
        cfg = iox2.config.default()
        cfg.global_cfg.prefix = iox2.FileName.new(prefix)
        cfg.global_cfg.root_path = iox2.Path.new(root)
        self.node = iox2.NodeBuilder.new().name(iox2.NodeName.new(node_name)).config(cfg) \
            .create(iox2.ServiceType.Ipc)
        est_data, est_event = self._open(ESTIMATE, Estimate, None, deadline)
        sup_data, sup_event = self._open(SUPERVISOR, Supervisor, None, deadline)
        cmd_data, cmd_event = self._open(COMMAND, Command, CommandHeader, deadline)
        st_data, st_event = self._open(STATUS, NodeStatus, None, deadline)
        self.estimates = est_data.subscriber_builder().buffer_size(QOS[ESTIMATE]["buffer"]).create()
        self.estimate_listener = est_event.listener_builder().create()
        self.orders = sup_data.subscriber_builder().buffer_size(QOS[SUPERVISOR]["buffer"]).create()
        self.order_listener = sup_event.listener_builder().create()
        self.commands = cmd_data.publisher_builder().create()
        self.command_notifier = cmd_event.notifier_builder().create()
        self.status_data = st_data
        self.status = st_data.publisher_builder().create()
        self.status_notifier = st_event.notifier_builder().create()
        self.waitset = iox2.WaitSetBuilder.new().create(iox2.ServiceType.Ipc)
        self.guards = [self.waitset.attach_notification(self.estimate_listener),
                       self.waitset.attach_notification(self.order_listener)]

    def _open(self, name: str, payload, header, deadline: float):
        return open_topic(self.iox2, self.node, name, payload, deadline, header)

    def controllers_with_id(self, controller_id: int) -> set[int]:
        """Pids of other live controllers with this id, from their heartbeats on the status
        topic: every controller sends one at least once a second, and a publisher hands its
        history to a new subscriber when it next sends, so 1.5 s of listening sees them all.
        The subscriber is dropped after."""
        sub = self.status_data.subscriber_builder().buffer_size(QOS[STATUS]["buffer"]).create()
        pids = set()
        until = time.monotonic() + 1.5
        try:
            while time.monotonic() < until:  # a start-up check, polled at 20 Hz for 1.5 s
                while (s := sub.receive()) is not None:
                    st = s.payload().contents
                    if (st.layout_version == LAYOUT_VERSION and st.role == NodeStatus.CONTROLLER
                            and st.id == controller_id and st.pid != os.getpid()
                            and st.phase not in (NodeStatus.FINISHED, NodeStatus.FAILED)):
                        pids.add(st.pid)
                    s.delete()
                time.sleep(0.05)
        finally:
            sub.delete()
        return {pid for pid in pids if process_runs(pid)}

    def send(self, publisher, notifier, value, header=None) -> None:
        sample = publisher.loan_uninit()
        if header is not None:
            sample.user_header().contents.controller_id = header.controller_id
            sample.user_header().contents.generation = header.generation
        sample.write_payload(value).send()
        notifier.notify()

    def drain(self, listener, subscriber, take) -> None:
        listener.try_wait()  # clear the wake-ups first, then read until empty
        while (s := subscriber.receive()) is not None:
            try:
                take(s.payload().contents)
            finally:
                s.delete()

    def close(self) -> None:
        close_ports(self, ("guards", "waitset", "estimate_listener", "order_listener", "estimates", "orders",
                           "commands", "command_notifier", "status", "status_notifier", "status_data"))


def run_is_live(run_dir: Path) -> bool:
    """Whether an `auvctl run` still holds DIR/.auvmpc.lock (src/record/lock.rs: an exclusive
    flock for as long as it runs, dropped by the kernel however it exits): a shared lock
    cannot be had then. The loop may end without a STOP (an error, a SIGKILL of auvctl) and
    leave its domain's files for a later cleaning while we are attached."""
    import fcntl
    try:
        fd = os.open(run_dir / ".auvmpc.lock", os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # closing drops a lock we got at once
    return False


def process_runs(pid: int) -> bool:
    """Whether process pid runs (a zombie does not), as src/process.rs reads /proc."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X", "x")


class Controller:
    """One controller process: the heartbeat, the answers, the latency files."""

    def __init__(self, ports: Ports, mpc: LinearMpc, args, latency_dir: Path, np):
        self.ports, self.mpc, self.np = ports, mpc, np
        self.header = CommandHeader(controller_id=args.id, generation=args.generation)
        self.scheme = SCHEMES[args.scheme]
        tag = f"controller-{args.id}"
        self.compute = LatencyLog(latency_dir, f"{tag}.compute")
        self.solve = LatencyLog(latency_dir, f"{tag}.solve")
        self.status = NodeStatus(layout_version=LAYOUT_VERSION, role=NodeStatus.CONTROLLER, id=args.id,
                                 phase=0, pid=os.getpid(), scheme=self.scheme,
                                 host=socket.gethostname().encode()[:32])
        self.last_status = 0.0
        self.last_tick = None
        self.answered = self.rejected = self.skipped = 0

    def publish_status(self, phase: int | None = None) -> None:
        if phase is not None:
            self.status.phase = phase
        self.status.tick = self.last_tick or 0
        self.status.misses, self.status.rejected = self.skipped, self.rejected
        self.status.p99_ns = self.compute.p99()
        self.ports.send(self.ports.status, self.ports.status_notifier, self.status)
        self.last_status = time.monotonic()

    def heartbeat(self) -> None:
        if time.monotonic() - self.last_status >= 1.0:
            self.publish_status()

    def answer(self, e: Estimate, received: int) -> None:
        np = self.np
        u_prev = np.array(e.applied_previous)
        tau, status, solve_ns = self.mpc.step(np.array(e.estimate), np.array(e.reference), u_prev,
                                              np.array(e.disturbance))
        delta = tau - u_prev
        compute_ns = time.perf_counter_ns() - received
        command = Command(layout_version=LAYOUT_VERSION, status=status, tick=e.tick, compute_ns=compute_ns,
                          solve_ns=solve_ns, iterations=0, scheme=self.scheme)
        command.tau[:] = [float(t) for t in tau]
        command.delta[:] = [float(d) for d in delta]
        self.ports.send(self.ports.commands, self.ports.command_notifier, command, self.header)
        self.compute.record(compute_ns)
        self.solve.record(solve_ns)
        self.last_tick = e.tick
        self.answered += 1

    def run(self, root: str, run_dir: Path) -> str:
        iox2, ports = self.ports.iox2, self.ports
        self.publish_status(NodeStatus.READY)
        while True:
            _, result = ports.waitset.wait_and_process_with_timeout(iox2.Duration.from_millis(500))
            if result in (iox2.WaitSetRunResult.Interrupt, iox2.WaitSetRunResult.TerminationRequest):
                return "a stopping signal (SIGINT or SIGTERM)"
            if not os.path.isdir(root) or not run_is_live(run_dir):
                return "the loop ended without a STOP (auvctl no longer runs on this directory)"
            self.heartbeat()
            stop = []
            ports.drain(ports.order_listener, ports.orders,
                        lambda s: stop.append(s.layout_version == LAYOUT_VERSION and s.mode == Supervisor.STOP))
            if any(stop):
                return "the supervisor's STOP"
            pending = []

            def take(e):
                received = time.perf_counter_ns()
                fresh = self.last_tick is None or e.tick > self.last_tick
                finite = all(map(math.isfinite, [*e.estimate, *e.applied_previous, *e.reference, *e.disturbance]))
                if not fresh or e.layout_version != LAYOUT_VERSION or not finite:
                    self.rejected += 1
                    return
                if pending:
                    self.skipped += 1
                    pending.clear()
                pending.append((Estimate.from_buffer_copy(e), received))

            ports.drain(ports.estimate_listener, ports.estimates, take)
            for e, received in pending:
                self.answer(e, received)
            self.compute.roll_if_due()
            self.solve.roll_if_due()

    def close(self) -> None:
        self.compute.close()
        self.solve.close()
        try:
            self.publish_status(NodeStatus.FINISHED)
        except Exception:  # the loop's files may be gone already
            pass


def parse_args(argv):
    p = argparse.ArgumentParser(
        prog="py_controller.py",
        description="A Python controller (linear MPC with numpy) that joins a running auvmpc loop as a "
                    "standby: `auvctl controllers DIR` lists it, `auvctl swap DIR --to ID` makes it active.")
    p.add_argument("--run", metavar="DIR", required=True,
                   help="the run directory of the running loop (auvctl run --out DIR)")
    p.add_argument("--id", type=int, required=True, metavar="N",
                   help="this controller's id (≥ 1, not taken by another controller of the loop)")
    p.add_argument("--scheme", choices=sorted(SCHEMES), default="lmpc",
                   help="the controller (default lmpc: linear MPC, closed form; custom: --controller's)")
    p.add_argument("--controller", metavar="FILE.py:CLASS",
                   help="with --scheme custom: the class of one's own controller (see scripts/pd_controller.py)")
    p.add_argument("--generation", type=int, default=1, metavar="G",
                   help="the generation in the command header (default 1; raise it when restarting an id)")
    p.add_argument("--timeout", type=float, default=30.0, metavar="SECONDS",
                   help="how long to wait for the run and its services to appear (default 30)")
    p.add_argument("--quiet", action="store_true", help="log only errors and the exit")
    args = p.parse_args(argv)
    if not 1 <= args.id <= 0xFFFF_FFFF:
        p.error("--id must be at least 1 (and fit u32)")
    if not 0 <= args.generation <= 0xFFFF_FFFF:
        p.error("--generation must fit u32")
    if not args.timeout > 0:
        p.error("--timeout must be positive")
    if (args.scheme == "custom") != (args.controller is not None):
        p.error("--controller FILE.py:CLASS goes with --scheme custom, and only with it")
    return args


def run(args) -> int:
    start = time.monotonic()
    run_dir = Path(args.run)
    args.domain, args.wait = None, True  # what resolve_domain reads
    label, prefix, root = resolve_domain(args, start + args.timeout)
    try:
        with open(run_dir / "config.toml", "rb") as f:
            cfg = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise UserError(f"cannot read {run_dir / 'config.toml'}: {e}", 2) from None
    try:
        import numpy as np
    except ImportError:
        raise UserError("numpy is missing: pip install numpy", 2) from None
    try:
        import hdrh.histogram  # noqa: F401
    except ImportError:
        raise UserError("the HdrHistogram module is missing: pip install hdrhistogram", 2) from None
    mpc = CustomController(args.controller, cfg, np) if args.scheme == "custom" else LinearMpc(cfg, np)
    iox2 = import_iceoryx2()
    latency_dir = run_dir / "latency"
    latency_dir.mkdir(exist_ok=True)
    try:
        ports = Ports(iox2, prefix, root, f"py-controller-{args.id}", start + args.timeout)
    except iox2.NodeCreationFailure as e:
        raise UserError(f"cannot create a node in domain {label}: {e}") from None
    taken = ports.controllers_with_id(args.id)
    if taken:
        ports.close()
        raise UserError(f"controller id {args.id} is taken by the running process(es) {sorted(taken)} of "
                        f"this loop: choose another --id (see `auvctl controllers --run {run_dir}`)", 2)
    controller = Controller(ports, mpc, args, latency_dir, np)
    if not args.quiet:
        log(f"controller {args.id} ({args.scheme}, python, pid {os.getpid()}) joined domain {label}; "
            f"answering as a standby")
    try:
        reason = controller.run(root, run_dir)
    finally:
        controller.close()
        ports.close()
    log(f"exiting after {controller.answered} commands (last tick {controller.last_tick}, "
        f"{controller.skipped} skipped, {controller.rejected} rejected): {reason}")
    return 0


def main(argv=None) -> int:
    return script_main(run, parse_args(sys.argv[1:] if argv is None else argv), log)


if __name__ == "__main__":
    sys.exit(main())
