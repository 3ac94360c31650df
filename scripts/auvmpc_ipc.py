"""What Python processes of an auvmpc loop share: the ctypes mirrors of the iceoryx2 samples,
the topics' names and pinned QoS, and where a run's iceoryx2 domain is.

The one owner of the sample types and QoS is the Rust crate (src/ipc/samples.rs,
src/ipc/services.rs); this module mirrors them for scripts/watch_state.py and
scripts/py_controller.py, and checks every mirror's size, alignment and field offsets at
import (the README's "Sample layouts" tables, layout version 3). Type identity in iceoryx2 is
type name + size + alignment, so the names are exactly the Rust #[type_name]s.

Needs the PyPI binding that matches the Rust side exactly: pip install iceoryx2==0.10.0.
"""

from __future__ import annotations

import ctypes
import gc
import os
import stat
import sys
import time
import tomllib
from pathlib import Path

LAYOUT_VERSION = 5
FINISHED = 1  # PlantState.flags bit 0
PLANT_STATE = "auv/plant/state"
ESTIMATE = "auv/estimate"
COMMAND = "auv/command"
SUPERVISOR = "auv/supervisor"
STATUS = "auv/status"

# QoS of the topics, exactly as src/ipc/services.rs pins them. iceoryx2 treats an opener's
# QoS as minimum requirements: asking for more than the service has is an open error.
QOS = {
    PLANT_STATE: dict(max_publishers=2, max_subscribers=16, history=1, buffer=64),
    ESTIMATE: dict(max_publishers=2, max_subscribers=16, history=1, buffer=64),
    COMMAND: dict(max_publishers=16, max_subscribers=4, history=0, buffer=256),
    SUPERVISOR: dict(max_publishers=4, max_subscribers=32, history=1, buffer=4),
    STATUS: dict(max_publishers=32, max_subscribers=8, history=16, buffer=64),
}
# Both topics watch_state.py reads have this QoS.
TOPIC_QOS = QOS[PLANT_STATE]


# ----------------------------------------------------------------------------------------
# Sample layouts (README "Sample layouts", layout version 3)
# ----------------------------------------------------------------------------------------
class PlantState(ctypes.Structure):
    """auvmpc::PlantState on auv/plant/state: the true state at the start of tick k."""

    _fields_ = [
        ("layout_version", ctypes.c_uint32),  # 0
        ("flags", ctypes.c_uint32),  # 4, bit 0: finished
        ("tick", ctypes.c_uint64),  # 8
        ("time", ctypes.c_double),  # 16, s
        ("state", ctypes.c_double * 6),  # 24, x y psi (earth) u v r (body)
        ("applied", ctypes.c_double * 3),  # 72, tau(k-1)
        ("applied_by", ctypes.c_uint32),  # 96
        ("padding", ctypes.c_uint32),  # 100
    ]

    @staticmethod
    def type_name() -> str:
        return "auvmpc::PlantState"


class Estimate(ctypes.Structure):
    """auvmpc::Estimate on auv/estimate: x̂(k)."""

    _fields_ = [
        ("layout_version", ctypes.c_uint32),  # 0
        ("filter", ctypes.c_uint32),  # 4, 0 truth 1 KF 2 EKF
        ("tick", ctypes.c_uint64),  # 8
        ("estimate", ctypes.c_double * 6),  # 16
        ("applied_previous", ctypes.c_double * 3),  # 64
        ("reference", ctypes.c_double * 6),  # 88
        ("disturbance", ctypes.c_double * 3),  # 136
    ]

    @staticmethod
    def type_name() -> str:
        return "auvmpc::Estimate"


def _check_layout(cls, size: int, offsets: dict[str, int]) -> None:
    assert ctypes.sizeof(cls) == size, f"{cls.__name__}: size {ctypes.sizeof(cls)} != {size}"
    assert ctypes.alignment(cls) == 8, f"{cls.__name__}: alignment {ctypes.alignment(cls)} != 8"
    for field, offset in offsets.items():
        got = getattr(cls, field).offset
        assert got == offset, f"{cls.__name__}.{field}: offset {got} != {offset}"


_check_layout(PlantState, 104, dict(layout_version=0, flags=4, tick=8, time=16, state=24,
                                    applied=72, applied_by=96, padding=100))
_check_layout(Estimate, 160, dict(layout_version=0, filter=4, tick=8, estimate=16,
                                  applied_previous=64, reference=88, disturbance=136))


class CommandHeader(ctypes.Structure):
    """auvmpc::CommandHeader, the user header of auv/command: who sent the command."""

    _fields_ = [
        ("controller_id", ctypes.c_uint32),  # 0, ≥ 1
        ("generation", ctypes.c_uint32),  # 4
    ]

    @staticmethod
    def type_name() -> str:
        return "auvmpc::CommandHeader"


class Command(ctypes.Structure):
    """auvmpc::Command on auv/command: a controller's τ(k) for the estimate of tick k."""

    _fields_ = [
        ("layout_version", ctypes.c_uint32),  # 0
        ("status", ctypes.c_uint32),  # 4, status + 10·fallback (0 solved, 5 held, ...)
        ("tick", ctypes.c_uint64),  # 8
        ("tau", ctypes.c_double * 3),  # 16, saturated (N, N, N·m)
        ("delta", ctypes.c_double * 3),  # 40, τ(k) − u(k−1)
        ("compute_ns", ctypes.c_uint64),  # 64
        ("solve_ns", ctypes.c_uint64),  # 72
        ("iterations", ctypes.c_uint32),  # 80
        ("scheme", ctypes.c_uint32),  # 84, 0 lmpc 1 nmpc 2 rnn 3 qp 255 no-op
    ]

    @staticmethod
    def type_name() -> str:
        return "auvmpc::Command"


class Supervisor(ctypes.Structure):
    """auvmpc::Supervisor on auv/supervisor: what the supervisor wants (mode 0 wait 1 run 2 stop)."""

    _fields_ = [
        ("layout_version", ctypes.c_uint32),  # 0
        ("mode", ctypes.c_uint32),  # 4
        ("active_id", ctypes.c_uint32),  # 8
        ("generation", ctypes.c_uint32),  # 12
        ("ticks", ctypes.c_uint64),  # 16
        ("effective_tick", ctypes.c_uint64),  # 24
        ("reason", ctypes.c_uint32),  # 32
        ("registry", ctypes.c_uint32),  # 36, 1: the fields below say whose samples count
        ("plant_pid", ctypes.c_uint32),  # 40
        ("estimator_pid", ctypes.c_uint32),  # 44
        ("link_pid", ctypes.c_uint32),  # 48
        ("controllers", ctypes.c_uint32),  # 52
        ("controller_ids", ctypes.c_uint32 * 12),  # 56
        ("controller_pids", ctypes.c_uint32 * 12),  # 104
    ]

    STOP = 2

    @staticmethod
    def type_name() -> str:
        return "auvmpc::Supervisor"


class NodeStatus(ctypes.Structure):
    """auvmpc::NodeStatus on auv/status: a process's heartbeat (at least once a second)."""

    _fields_ = [
        ("layout_version", ctypes.c_uint32),  # 0
        ("role", ctypes.c_uint32),  # 4, 1 plant 2 estimator 3 controller
        ("id", ctypes.c_uint32),  # 8
        ("phase", ctypes.c_uint32),  # 12, 1 ready 2 running 3 finished 4 failed
        ("tick", ctypes.c_uint64),  # 16
        ("pid", ctypes.c_uint32),  # 24
        ("scheme", ctypes.c_uint32),  # 28
        ("misses", ctypes.c_uint64),  # 32
        ("rejected", ctypes.c_uint64),  # 40
        ("p99_ns", ctypes.c_uint64),  # 48
        ("linked", ctypes.c_uint32),  # 56, 1 over a link from another host (auvctl join)
        ("padding", ctypes.c_uint32),  # 60
        ("host", ctypes.c_char * 32),  # 64, host name, NUL-padded
    ]

    CONTROLLER = 3
    READY, RUNNING, FINISHED, FAILED = 1, 2, 3, 4

    @staticmethod
    def type_name() -> str:
        return "auvmpc::NodeStatus"


def _check_align(cls, size: int, align: int) -> None:
    assert ctypes.sizeof(cls) == size, f"{cls.__name__}: size {ctypes.sizeof(cls)} != {size}"
    assert ctypes.alignment(cls) == align, f"{cls.__name__}: alignment {ctypes.alignment(cls)} != {align}"


_check_align(CommandHeader, 8, 4)
_check_layout(Command, 88, dict(layout_version=0, status=4, tick=8, tau=16, delta=40, compute_ns=64,
                                solve_ns=72, iterations=80, scheme=84))
_check_layout(Supervisor, 152, dict(layout_version=0, mode=4, active_id=8, generation=12, ticks=16,
                                    effective_tick=24, reason=32, registry=36, plant_pid=40, estimator_pid=44,
                                    link_pid=48, controllers=52, controller_ids=56, controller_pids=104))
_check_layout(NodeStatus, 96, dict(layout_version=0, role=4, id=8, phase=12, tick=16, pid=24, scheme=28,
                                   misses=32, rejected=40, p99_ns=48, linked=56, padding=60, host=64))


class UserError(Exception):
    """An expected failure: printed as one clear message, no traceback."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


# ----------------------------------------------------------------------------------------
# Where the run's domain is
# ----------------------------------------------------------------------------------------
# The longest runtime directory whose socket paths fit in sun_path (src/ipc/domain.rs).
MAX_RUNTIME_DIR = 23


def runtime_dir() -> str:
    """This user's auvmpc runtime directory, chosen as src/ipc/domain.rs's runtime_dir() does:
    $XDG_RUNTIME_DIR/auvmpc if that is a directory of this user with mode 0700 and short
    enough, else /dev/shm/auv-<uid> (tmpfs) or, without /dev/shm, /tmp/auvmpc-<uid>."""
    uid = os.getuid()
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg and os.path.isabs(xdg):
        candidate = os.path.join(xdg, "auvmpc")
        try:
            st = os.lstat(xdg)
        except OSError:
            st = None
        if (st is not None and stat.S_ISDIR(st.st_mode) and st.st_uid == uid
                and st.st_mode & 0o077 == 0 and len(os.fsencode(candidate)) <= MAX_RUNTIME_DIR):
            return candidate
    if os.path.isdir("/dev/shm"):
        return f"/dev/shm/auv-{uid}"
    return f"/tmp/auvmpc-{uid}"


def domain_of_name(name: str) -> tuple[str, str, str]:
    """(label, prefix, root) as auvmpc's src/ipc/domain.rs derives them from a domain name."""
    if not (1 <= len(name) <= 16 and all(c.islower() or c.isdigit() or c == "-" for c in name)
            and name.isascii()):
        raise UserError(f"--domain {name!r}: a domain name is 1-16 of a-z 0-9 '-' "
                        "(e.g. r23936a1f, see the prefix in DIR/config/iceoryx2.toml)", 2)
    # The prefix has '-' replaced by '_'; the root path keeps the name as given.
    return name, f"auv_{name.replace('-', '_')}_", f"{runtime_dir()}/{name}/"


def domain_of_run(run: Path, waiting: bool = False) -> tuple[str, str, str]:
    """(label, prefix, root) read from RUN/config/iceoryx2.toml."""
    if not run.exists():
        raise UserError(f"run directory {run} does not exist: pass the --out DIR of an "
                        "`auvctl run`" + ("" if waiting else " (or use --wait to wait for it to appear)"), 2)
    if not run.is_dir():
        raise UserError(f"{run} is not a directory: pass the --out DIR of an `auvctl run`", 2)
    toml_path = run / "config" / "iceoryx2.toml"
    if not toml_path.is_file():
        raise UserError(f"{toml_path} not found: {run} is not an `auvctl run` directory, or the run "
                        "has not started yet" + ("" if waiting else " (use --wait to wait for it)"), 2)
    try:
        with open(toml_path, "rb") as f:
            doc = tomllib.load(f)
        prefix = doc["global"]["prefix"]
        root = doc["global"]["root-path"]
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise UserError(f"cannot read {toml_path}: {e}", 2) from None
    except (KeyError, TypeError):
        raise UserError(f"{toml_path} has no [global] prefix and root-path: it is not the "
                        "iceoryx2.toml auvctl writes", 2) from None
    if not isinstance(prefix, str) or not isinstance(root, str):
        raise UserError(f"{toml_path}: [global] prefix and root-path must be strings", 2)
    return f"{prefix} (from {toml_path})", prefix, root


def resolve_domain(args, deadline: float) -> tuple[str, str, str]:
    """The domain, waiting (with --wait) until a run directory with a live domain appears."""
    while True:
        try:
            if args.run is not None:
                label, prefix, root = domain_of_run(Path(args.run), args.wait)
            else:
                label, prefix, root = domain_of_name(args.domain)
            if os.path.isdir(root):
                return label, prefix, root
            problem = UserError(
                f"domain {label} is not live: its root path {root} does not exist. The loop is not "
                "running (auvctl removes a run's iceoryx2 files when it ends); start it with "
                "`auvctl run ... --out DIR` and pass --run DIR while it runs", 1)
        except UserError as e:
            if e.code == 2 and (args.domain is not None or not args.wait):
                raise
            problem = e
        if not args.wait or time.monotonic() >= deadline:
            raise problem
        # Waiting for a run to appear is a start-up poll of the file system (20 Hz), not
        # of samples. A stale toml left by an earlier --force run has no live root, so it
        # is read again until auvctl has written the new one.
        time.sleep(0.05)


# ----------------------------------------------------------------------------------------
# iceoryx2
# ----------------------------------------------------------------------------------------
def import_iceoryx2():
    try:
        import iceoryx2 as iox2
    except ImportError:
        raise UserError("the Python module iceoryx2 is missing: pip install iceoryx2==0.10.0 "
                        "(it must match the Rust crate's 0.10.0 exactly)", 2) from None
    return iox2


def open_error_hint(err: str) -> str:
    hints = {
        "DoesNotExist": "the service does not exist (yet): is the loop running?",
        "IncompatibleTypes": "type name/size/alignment differ: the run was built with another "
                             "layout or iceoryx2 version than this script (layout 3, iceoryx2 0.10.0)",
        "DoesNotSupportRequestedAmountOfSubscribers": "all 16 subscriber slots are taken (or dead "
                                                      "readers still hold them: see iox2 node list)",
        "DoesNotSupportRequestedAmountOfListeners": "all listener slots are taken",
        "ExceedsMaxNumberOfNodes": "the service's node limit is reached",
    }
    for key, hint in hints.items():
        if key in err:
            return hint
    return "the QoS this script asks for differs from src/ipc/services.rs"




def open_topic(iox2, node, name: str, payload, deadline: float, header=None):
    """The publish-subscribe service `name` (payload type, optional user header type) and its
    event service, opened with the pinned QoS of QOS[name] — open(), never open_or_create():
    an outside process joins a loop's services, it never makes them. Retries until `deadline`
    while they do not exist yet (the loop may be creating them)."""
    service_name = iox2.ServiceName.new(name)
    q = QOS[name]
    while True:
        try:
            builder = node.service_builder(service_name).publish_subscribe(payload)
            if header is not None:
                builder = builder.user_header(header)
            data = (builder.max_publishers(q["max_publishers"]).max_subscribers(q["max_subscribers"])
                    .history_size(q["history"]).subscriber_max_buffer_size(q["buffer"])
                    .enable_safe_overflow(True).open())
            event = (node.service_builder(service_name).event()
                     .max_notifiers(q["max_publishers"] + 2)
                     .max_listeners(q["max_subscribers"] + 2).open())
            return data, event
        except (iox2.PublishSubscribeOpenError, iox2.EventOpenError) as e:
            err = str(e.args[0] if e.args else e)
            kind = "event service" if isinstance(e, iox2.EventOpenError) else "service"
            if "DoesNotExist" in err and time.monotonic() < deadline:
                time.sleep(0.05)  # start-up only: the loop may be creating its services
                continue
            raise UserError(f"cannot open the {kind} {name}: {err}: {open_error_hint(err)}") from None


def script_main(run, args, log) -> int:
    """Runs `run(args)` as a script's main: a UserError is one line (its exit code), Ctrl-C
    is 130, a closed stdout (piped into `head`) is a normal end."""
    try:
        return run(args)
    except UserError as e:
        log(f"error: {e}")
        return e.code
    except KeyboardInterrupt:
        log("interrupted")
        return 130
    except BrokenPipeError:
        return 0


def close_ports(holder, names) -> None:
    """Deletes the iceoryx2 objects held in holder's attributes `names` (ports, WaitSet guards,
    lists of them) in that order, then its node: a node left with live ports ends `Dead`
    instead of gone. Objects already gone with the run's files are skipped."""
    for name in names:
        obj = holder.__dict__.pop(name, None)
        for o in (obj if isinstance(obj, list) else [obj]):
            if o is not None and hasattr(o, "delete"):
                try:
                    o.delete()
                except Exception:  # already gone with the run's files
                    pass
    holder.__dict__.pop("node", None)
    gc.collect()
