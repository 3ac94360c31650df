#!/usr/bin/env python3
"""Watch a live auvmpc loop: print x(k) and x̂(k) of every tick, read over iceoryx2.

    watch_state.py (--run DIR | --domain NAME) [--ticks N] [--timeout S] [--wait]
                   [--csv FILE] [--plot] [--plot-file PNG] [--quiet]

Subscribes to `auv/plant/state` (auvmpc::PlantState) and `auv/estimate` (auvmpc::Estimate)
of the run's iceoryx2 domain, sleeps on their event services with a WaitSet (no busy
polling) and prints one line per tick: tick, t, the true state x y psi u v r and the
estimate xhat ... rhat (estimate k paired with state k).

It stops at the plant's "finished" sample (flags bit 0, sent after the last tick), after
--ticks ticks, when no sample has arrived for --timeout seconds, or on Ctrl-C.

Exit codes: 0 the run finished or --ticks were printed; 1 nothing arrived, the loop went
silent before finishing, or an iceoryx2 error; 2 bad arguments, run directory or
config/iceoryx2.toml; 130 interrupted.

Needs the PyPI binding that matches the Rust side exactly: pip install iceoryx2==0.10.0.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from auvmpc_ipc import (  # the shared mirrors and domain lookup (scripts/auvmpc_ipc.py)
    ESTIMATE, FINISHED, LAYOUT_VERSION, PLANT_STATE, TOPIC_QOS, Estimate, PlantState, UserError,
    close_ports, import_iceoryx2, open_topic, resolve_domain, script_main,
)

NODE_NAME = "watch_state"
STATE_COLUMNS = ["x", "y", "psi", "u", "v", "r"]
CSV_HEADER = ["tick", "t", *STATE_COLUMNS, *(c + "hat" for c in STATE_COLUMNS)]


def log(msg: str) -> None:
    print(f"watch_state: {msg}", file=sys.stderr, flush=True)


class Reader:
    """A node with a subscriber and a listener on both topics, attached to one WaitSet."""

    def __init__(self, iox2, prefix: str, root: str, deadline: float):
        self.iox2 = iox2
        cfg = iox2.config.default()
        cfg.global_cfg.prefix = iox2.FileName.new(prefix)
        cfg.global_cfg.root_path = iox2.Path.new(root)
        self.node = iox2.NodeBuilder.new().name(iox2.NodeName.new(NODE_NAME)).config(cfg) \
            .create(iox2.ServiceType.Ipc)
        # The state subscriber is created before the estimate subscriber so that any estimate
        # k received has its state k received too.
        self.state_sub, self.state_listener = self._open(PlantState, PLANT_STATE, deadline)
        self.est_sub, self.est_listener = self._open(Estimate, ESTIMATE, deadline)
        self.waitset = iox2.WaitSetBuilder.new().create(iox2.ServiceType.Ipc)
        self.state_guard = self.waitset.attach_notification(self.state_listener)
        self.est_guard = self.waitset.attach_notification(self.est_listener)

    def _open(self, payload, name: str, deadline: float):
        iox2 = self.iox2
        q = TOPIC_QOS
        data, event = open_topic(iox2, self.node, name, payload, deadline)
        port_name = iox2.PortName.new(NODE_NAME)
        try:
            sub = data.subscriber_builder().name(port_name).buffer_size(q["buffer"]).create()
        except TypeError:
            sub = data.subscriber_builder().buffer_size(q["buffer"]).create()
        try:
            listener = event.listener_builder().name(port_name).create()
        except (TypeError, AttributeError):
            listener = event.listener_builder().create()
        return sub, listener

    def wait(self, timeout_s: float):
        """Blocks until a listener fires or timeout_s; returns (woke_state, woke_est, result)."""
        iox2 = self.iox2
        ms = max(1, int(timeout_s * 1000))
        ids, result = self.waitset.wait_and_process_with_timeout(iox2.Duration.from_millis(ms))
        ws, we = False, False
        for a in ids:
            ws |= a.has_event_from(self.state_guard)
            we |= a.has_event_from(self.est_guard)
        return ws, we, result

    @staticmethod
    def _drain(listener, sub, convert):
        listener.try_wait()  # clear the wake-ups first, then read until empty
        out = []
        while (s := sub.receive()) is not None:
            try:
                out.append(convert(s.payload().contents))
            finally:
                s.delete()  # release the shared-memory sample at once
        return out

    def drain_states(self):
        return self._drain(self.state_listener, self.state_sub,
                           lambda p: (p.layout_version, p.flags, p.tick, p.time, tuple(p.state)))

    def drain_estimates(self):
        return self._drain(self.est_listener, self.est_sub,
                           lambda p: (p.layout_version, p.tick, tuple(p.estimate)))

    def close(self):
        """Drops every port, then the node, so that the node ends Alive→gone (not Dead)."""
        close_ports(self, ("state_guard", "est_guard", "waitset", "state_listener", "est_listener",
                           "state_sub", "est_sub"))


# ----------------------------------------------------------------------------------------
# Output
# ----------------------------------------------------------------------------------------
class Plot:
    """Live matplotlib figure: x-y path and the six states over time, truth vs estimate."""

    def __init__(self, file: str | None):
        try:
            import matplotlib
            import matplotlib.pyplot as plt
        except ImportError:
            raise UserError("--plot needs matplotlib: pip install matplotlib", 2) from None
        self.plt = plt
        self.interactive = matplotlib.get_backend().lower() not in ("agg", "pdf", "ps", "svg",
                                                                   "cairo", "template")
        self.file = file or (None if self.interactive else "watch_state.png")
        if not self.interactive:
            log(f"no display (matplotlib backend {matplotlib.get_backend()}): the plot is saved "
                f"to {self.file} at the end instead of shown live")
        self.fig, axes = plt.subplots(2, 4, figsize=(14, 6))
        self.fig.suptitle("auvmpc: true state (solid) and estimate (dashed)")
        self.ax_xy = axes[0][0]
        self.ax_xy.set_xlabel("y [m] (east)")
        self.ax_xy.set_ylabel("x [m] (north)")
        self.ax_xy.set_aspect("equal", adjustable="datalim")
        (self.l_xy,) = self.ax_xy.plot([], [], "-", label="x")
        (self.l_xy_hat,) = self.ax_xy.plot([], [], "--", label="x̂")
        self.ax_xy.legend(loc="best", fontsize="small")
        self.ax_ts = [axes[0][1], axes[0][2], axes[0][3], axes[1][1], axes[1][2], axes[1][3]]
        units = ["m", "m", "rad", "m/s", "m/s", "rad/s"]
        self.lines = []
        for ax, name, unit in zip(self.ax_ts, STATE_COLUMNS, units):
            ax.set_title(f"{name} [{unit}]", fontsize="small")
            (a,) = ax.plot([], [], "-")
            (b,) = ax.plot([], [], "--")
            self.lines.append((a, b))
        for ax in self.ax_ts[3:]:
            ax.set_xlabel("t [s]")
        axes[1][0].axis("off")
        self.t, self.x, self.xhat = [], [], []
        self.last_draw = 0.0
        self.fig.tight_layout()
        if self.interactive:
            plt.ion()
            plt.show(block=False)

    def add(self, t: float, x, xhat) -> None:
        self.t.append(t)
        self.x.append(x if x is not None else (math.nan,) * 6)
        self.xhat.append(xhat if xhat is not None else (math.nan,) * 6)

    def redraw(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self.t or (not force and now - self.last_draw < 0.25):
            return
        self.last_draw = now
        col = lambda rows, i: [r[i] for r in rows]  # noqa: E731
        self.l_xy.set_data(col(self.x, 1), col(self.x, 0))
        self.l_xy_hat.set_data(col(self.xhat, 1), col(self.xhat, 0))
        for i, (a, b) in enumerate(self.lines):
            a.set_data(self.t, col(self.x, i))
            b.set_data(self.t, col(self.xhat, i))
        for ax in [self.ax_xy, *self.ax_ts]:
            ax.relim()
            ax.autoscale_view()
        if self.interactive:
            self.fig.canvas.draw_idle()
            self.fig.canvas.flush_events()

    def finish(self) -> None:
        self.redraw(force=True)
        if self.file:
            self.fig.savefig(self.file, dpi=90)
            log(f"plot saved to {self.file}")
        if self.interactive:
            log("close the plot window to exit")
            self.plt.ioff()
            self.plt.show()


def fmt_row(tick: int, t: float, x, xhat) -> str:
    f = lambda v: "           -" if v is None else f"{v: 12.6f}"  # noqa: E731
    xs = x if x is not None else (None,) * 6
    hs = xhat if xhat is not None else (None,) * 6
    return (f"{tick:6d} {t:9.3f} " + " ".join(f(v) for v in xs) + "  | " +
            " ".join(f(v) for v in hs))


def print_header(out) -> None:
    cols = "".join(f"{c:>13}" for c in STATE_COLUMNS)
    hats = "".join(f"{c + 'hat':>13}" for c in STATE_COLUMNS)
    print(f"{'tick':>6} {'t':>9}{cols}  |{hats}", file=out, flush=True)


# ----------------------------------------------------------------------------------------
# Pairing estimate k with state k
# ----------------------------------------------------------------------------------------
class Pairer:
    """Collects states and estimates by tick and releases ticks in order.

    Both topics deliver in tick order, so once a later tick has arrived on a topic the
    missing earlier tick of that topic is lost (an overflow of the subscriber buffer): the
    tick is released with that half missing and counted."""

    def __init__(self):
        self.states: dict[int, tuple[float, tuple]] = {}
        self.estimates: dict[int, tuple] = {}
        self.first_tick: int | None = None
        self.max_state = -1
        self.max_est = -1
        self.missing_state = 0
        self.missing_est = 0

    def add_state(self, tick: int, t: float, x: tuple) -> None:
        if self.first_tick is None:
            self.first_tick = tick
            for k in [k for k in self.estimates if k < tick]:
                del self.estimates[k]  # estimates of ticks before we saw any state
        self.states[tick] = (t, x)
        self.max_state = max(self.max_state, tick)

    def add_estimate(self, tick: int, xhat: tuple) -> None:
        if self.first_tick is not None and tick < self.first_tick:
            return
        self.estimates[tick] = xhat
        self.max_est = max(self.max_est, tick)

    def ready(self, final: bool = False):
        """Yields (tick, t, x or None, xhat or None) in tick order as far as known."""
        if self.first_tick is None:
            return
        while self.states or self.estimates:
            k = min(min(self.states, default=math.inf), min(self.estimates, default=math.inf))
            s, e = self.states.get(k), self.estimates.get(k)
            if s is not None and e is not None:
                pass
            elif s is not None and (final or self.max_est > k):
                self.missing_est += 1
            elif e is not None and (final or self.max_state > k):
                self.missing_state += 1
            else:
                return
            self.states.pop(k, None)
            self.estimates.pop(k, None)
            yield k, (s[0] if s else math.nan), (s[1] if s else None), e


# ----------------------------------------------------------------------------------------
def parse_args(argv):
    p = argparse.ArgumentParser(
        prog="watch_state.py",
        description="Print the true state and the estimate of every tick of a live auvmpc loop "
                    "(iceoryx2 topics auv/plant/state and auv/estimate).")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--run", metavar="DIR", help="the run directory (auvctl run --out DIR); "
                       "its config/iceoryx2.toml names the domain")
    where.add_argument("--domain", metavar="NAME", help="the domain name, e.g. r23936a1f "
                       "(prefix auv_NAME_, root RUNTIME/NAME/ with RUNTIME $XDG_RUNTIME_DIR/auvmpc "
                       "or /dev/shm/auv-UID, as auvctl run prints it)")
    p.add_argument("--ticks", type=int, metavar="N", help="stop after N ticks")
    p.add_argument("--timeout", type=float, default=10.0, metavar="SECONDS",
                   help="give up when nothing has arrived for this long (default 10; also bounds "
                        "waiting for the services and, with --wait, for the run to appear)")
    p.add_argument("--wait", action="store_true",
                   help="wait (up to --timeout) for the run directory and its domain to appear, "
                        "e.g. when started together with auvctl run")
    p.add_argument("--csv", metavar="FILE", help="write tick,t,x..r,xhat..rhat rows (full precision)")
    p.add_argument("--plot", action="store_true", help="plot live with matplotlib")
    p.add_argument("--plot-file", metavar="PNG", help="with --plot: also save the figure here at the end")
    p.add_argument("--quiet", action="store_true", help="no per-tick lines, only the summary")
    args = p.parse_args(argv)
    if args.ticks is not None and args.ticks < 1:
        p.error("--ticks must be at least 1")
    if not args.timeout > 0:
        p.error("--timeout must be positive")
    return args


def run(args) -> int:
    start = time.monotonic()
    label, prefix, root = resolve_domain(args, start + args.timeout)
    iox2 = import_iceoryx2()
    csv_file = None
    if args.csv:
        try:
            csv_file = open(args.csv, "w", encoding="utf-8")
        except OSError as e:
            raise UserError(f"cannot write --csv {args.csv}: {e.strerror}", 2) from None
        csv_file.write(",".join(CSV_HEADER) + "\n")
    plot = Plot(args.plot_file) if args.plot else None

    try:
        reader = Reader(iox2, prefix, root, start + args.timeout)
    except iox2.NodeCreationFailure as e:
        raise UserError(f"cannot create a node in domain {label} (root {root}): {e}") from None
    except (iox2.SubscriberCreateError, iox2.ListenerCreateError) as e:
        raise UserError(f"cannot subscribe in domain {label}: {e!r} (are 16 readers attached "
                        "already, or dead ones left? see `iox2 node list`)") from None
    if not args.quiet:
        log(f"attached to domain {label}; waiting for ticks")
        print_header(sys.stdout)

    pairer = Pairer()
    printed = invalid = 0
    first = last = None
    finished_tick = None
    stop_reason = None
    last_arrival = time.monotonic()
    code = 0

    def emit(final=False):
        nonlocal printed, first, last
        for k, t, x, xhat in pairer.ready(final):
            if args.ticks is not None and printed >= args.ticks:
                return
            printed += 1
            first = k if first is None else first
            last = k
            if not args.quiet:
                print(fmt_row(k, t, x, xhat), flush=True)
            if csv_file:
                vals = [*(x or ("",) * 6), *(xhat or ("",) * 6)]
                csv_file.write(",".join([str(k), repr(t) if x else ""] +
                                        [repr(v) if v != "" else "" for v in vals]) + "\n")
            if plot:
                plot.add(t, x, xhat)

    debug = os.environ.get("WATCH_STATE_DEBUG") == "1"

    def take(states, estimates):
        nonlocal invalid, finished_tick, last_arrival
        if debug and (states or estimates):
            log(f"debug: states {[s[2] for s in states]} estimates {[e[1] for e in estimates]}")
        if states or estimates:
            last_arrival = time.monotonic()
        for version, flags, tick, t, x in states:
            if version != LAYOUT_VERSION:
                invalid += 1
                continue
            if flags & FINISHED:
                finished_tick = tick
                continue
            pairer.add_state(tick, t, x)
        for version, tick, xhat in estimates:
            if version != LAYOUT_VERSION:
                invalid += 1
                continue
            pairer.add_estimate(tick, xhat)

    try:
        while True:
            idle = time.monotonic() - last_arrival
            if idle >= args.timeout:
                stop_reason = "timeout"
                break
            wait_s = args.timeout - idle
            if plot:
                wait_s = min(wait_s, 0.1)
            _, _, result = reader.wait(wait_s)
            if result in (iox2.WaitSetRunResult.Interrupt, iox2.WaitSetRunResult.TerminationRequest):
                stop_reason = "interrupted"
                break
            # Drain both on any wake-up: a sample can be in the buffer without its own wake-up
            # (sent between our subscriber's and our listener's creation). States first: a
            # PlantState k is always sent before the Estimate k.
            take(reader.drain_states(), reader.drain_estimates())
            emit()
            if plot:
                plot.redraw()
            if args.ticks is not None and printed >= args.ticks:
                stop_reason = "ticks"
                break
            if finished_tick is not None:
                # The last estimate was sent before the finished state; allow a short grace
                # for one that is still on its way, then release what is left.
                grace_end = time.monotonic() + 0.5
                while pairer.max_est < finished_tick - 1 and pairer.states and \
                        time.monotonic() < grace_end:
                    reader.wait(grace_end - time.monotonic())
                    take([], reader.drain_estimates())
                emit(final=True)
                stop_reason = "finished"
                break
        if stop_reason in ("timeout", "interrupted"):
            emit(final=True)
    finally:
        reader.close()
        if csv_file:
            csv_file.close()

    ticks = f"{printed} ticks" + (f" ({first}..{last})" if printed else "")
    extra = []
    if pairer.missing_state or pairer.missing_est:
        extra.append(f"{pairer.missing_state} without state, {pairer.missing_est} without estimate "
                     "(subscriber buffer overflowed)")
    if invalid:
        extra.append(f"{invalid} samples with a layout version other than {LAYOUT_VERSION} skipped")
    extra = ("; " + "; ".join(extra)) if extra else ""
    if stop_reason == "finished":
        log(f"run finished after tick {finished_tick - 1}: received {ticks}{extra}")
    elif stop_reason == "ticks":
        log(f"stopped after {ticks}{extra}")
    elif stop_reason == "interrupted":
        log(f"interrupted: received {ticks}{extra}")
        code = 130
    elif printed == 0:
        log(f"nothing arrived from domain {label} within {args.timeout:g} s: is the loop running "
            "and ticking? (check --run/--domain; a lockstep run may be over before attaching)")
        code = 1
    else:
        log(f"no sample for {args.timeout:g} s after tick {last}, and no finished sample: the loop "
            f"stopped or stalled; received {ticks}{extra}")
        code = 1
    if args.csv:
        log(f"wrote {args.csv}")
    if plot:
        plot.finish()
    return code


def main(argv=None) -> int:
    return script_main(run, parse_args(sys.argv[1:] if argv is None else argv), log)


if __name__ == "__main__":
    sys.exit(main())
