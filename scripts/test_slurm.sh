#!/usr/bin/env bash
# scripts/sweep_slurm.sh and its recover.sh on a real single-node Slurm: installs Debian's
# slurm-wlm and munge with apt-get if missing, starts a private munged, slurmctld and slurmd
# (their own key, socket, ports, state and logs in a temporary directory; /etc is not touched),
# runs experiment 1 with 2 seeds (24 loops) in 3 shards with a site option (--time=00:10:00),
# cancels task 2 while it runs, checks that the merge was cancelled and wrote nothing, runs the
# recover.sh that sweep_slurm.sh names, and checks the recovered merge against one unsharded
# `auvctl exp` of the same configuration: the same runs, every trajectory.csv byte-identical,
# config.toml identical, summary.json's metrics equal (but for the measured `timing` and
# `runtime_us`, as tests/sweeps.rs compares merges). Also checks the batch scripts (the site
# option as an #SBATCH line, 3 CPUs a task), one log per attempt (task 2's cancelled attempt
# and its rerun), recover.sh's refusal while a task is still running, its --dry-run (nothing
# submitted) and its finding of an unfinished shard (a loop without summary.json).
#
#   scripts/test_slurm.sh          (as root, or with passwordless sudo; AUVCTL=path uses that
#                                   build, else target/release/auvctl, built if missing)
#
# Task 2 is cancelled deterministically: the test's Slurm has a TaskProlog that holds task 2 of
# an array (running, its log open, its shard not started) while a gate file exists; the test
# waits for the hold, cancels the task, waits until it has ended, and only then removes the
# gate. Every wait polls for its event, bounded. The daemons are stopped and the temporary
# directory removed on exit, however it exits. Exit 0 with "test_slurm: skipped: …" where
# Slurm cannot be had (not root and no passwordless sudo, or apt-get cannot install it).
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
me=test_slurm
started=$SECONDS
PATH=$PATH:/usr/sbin:/sbin # slurmctld, slurmd, munged

say() { echo "$me: $*"; }
skip() {
    say "skipped: $*"
    exit 0
}
fail() {
    echo "$me: FAILED: $*" >&2
    exit 1
}

auvctl=${AUVCTL:-target/release/auvctl}
if [ -z "${AUVCTL:-}" ] && [ ! -x "$auvctl" ]; then
    cargo build --release --quiet --bins
fi
[ -x "$auvctl" ] || fail "$auvctl: no such executable (set AUVCTL=path/to/auvctl)"
auvctl=$(cd "$(dirname "$auvctl")" && pwd)/$(basename "$auvctl")
for bin in auv-plant auv-estimator auv-controller; do
    [ -x "$(dirname "$auvctl")/$bin" ] || fail "$(dirname "$auvctl")/$bin is missing: auvctl runs the loops with it"
done

# Root: to install the packages and run slurmctld, slurmd and munged.
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
        exec sudo -n env "PATH=$PATH" "AUVCTL=$auvctl" bash "$repo/scripts/test_slurm.sh" "$@"
    fi
    skip "needs root, or passwordless sudo, to install and run slurmctld, slurmd and munged"
fi

# The packages, only if missing. No daemon is to start from the install: a policy-rc.d that
# says no, unless the machine has one (removed after the install).
policy_made=0
missing_commands() {
    local cmd
    for cmd in slurmctld slurmd sbatch squeue scancel scontrol sinfo munged munge; do
        command -v "$cmd" >/dev/null || echo "$cmd"
    done
}
if [ -n "$(missing_commands)" ]; then
    command -v apt-get >/dev/null || skip "$(missing_commands | xargs) not installed, and no apt-get to install slurm-wlm and munge"
    say "installing slurm-wlm and munge with apt-get (missing: $(missing_commands | xargs))"
    if [ ! -e /usr/sbin/policy-rc.d ]; then
        trap 'rm -f /usr/sbin/policy-rc.d' EXIT
        printf '#!/bin/sh\n# test_slurm.sh: no daemon starts from its install (removed after it)\nexit 101\n' >/usr/sbin/policy-rc.d
        chmod 755 /usr/sbin/policy-rc.d
        policy_made=1
    fi
    installed=1
    { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends slurm-wlm munge; } \
        >/tmp/test_slurm.apt.log 2>&1 || installed=0
    if [ "$policy_made" = 1 ]; then
        rm -f /usr/sbin/policy-rc.d
        trap - EXIT
    fi
    if [ "$installed" = 0 ] || [ -n "$(missing_commands)" ]; then
        tail -5 /tmp/test_slurm.apt.log >&2
        skip "apt-get cannot install slurm-wlm and munge (its last lines above; all of it in /tmp/test_slurm.apt.log)"
    fi
    rm -f /tmp/test_slurm.apt.log
fi
command -v python3 >/dev/null || fail "python3 is needed to compare the summaries"

# ---- A private single-node cluster in a temporary directory ----
# munged wants its socket's directory and every one above it searchable by all.
state=$(mktemp -d "${TMPDIR:-/tmp}/test_slurm.XXXXXX")
chmod 755 "$state"
mkdir -p "$state/munge" "$state/ctld" "$state/spool" "$state/log"
munged_pid="" ctld_pid="" slurmd_pid=""
# A job's states once it is over (anything else is queued, starting, running or completing).
ended='COMPLETED|CANCELLED|FAILED|TIMEOUT|NODE_FAIL|PREEMPTED|OUT_OF_MEMORY|BOOT_FAIL|DEADLINE'

stop() { # PID NAME: SIGTERM, up to 10 s, then SIGKILL; reaped.
    local pid=$1 i
    [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null || return 0
    kill -TERM "$pid" 2>/dev/null || true
    for ((i = 0; i < 100; i++)); do
        kill -0 "$pid" 2>/dev/null || break
        sleep 0.1
    done
    if kill -0 "$pid" 2>/dev/null; then
        echo "$me: $2 (pid $pid) did not stop on SIGTERM within 10 s: SIGKILL" >&2
        kill -KILL "$pid" 2>/dev/null || true
    fi
    wait "$pid" 2>/dev/null || true
}
cleanup() {
    local rc=$? i left
    trap - EXIT INT TERM
    if [ "$rc" -ne 0 ] && [ -d "$state/log" ]; then
        for log in "$state"/log/*.log "$state"/log/*.stderr "$state"/cluster/exp1/slurm/*.out; do
            [ -f "$log" ] || continue
            # A daemon's stderr only if it died before it opened its log file.
            [[ "$log" != *.stderr ]] || [ ! -f "${log%.stderr}.log" ] || continue
            echo "---- $log (last lines)" >&2
            tail -15 "$log" >&2
        done
    fi
    # No job may outlive the cluster: cancel what is left and wait for it (bounded).
    if [ -n "$ctld_pid" ] && kill -0 "$ctld_pid" 2>/dev/null; then
        scancel --quiet --user=root 2>/dev/null || true
        for ((i = 0; i < 150; i++)); do
            left=$(squeue --noheader --states=all --format=%T 2>/dev/null) || break
            grep -q -v -x -E "$ended" <<<"$left" || break
            sleep 0.2
        done
    fi
    stop "$slurmd_pid" slurmd
    stop "$ctld_pid" slurmctld
    stop "$munged_pid" munged
    if [ "${TEST_SLURM_KEEP:-0}" = 1 ]; then
        echo "$me: kept $state (TEST_SLURM_KEEP=1)" >&2
    else
        rm -rf "$state"
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# until_true SECONDS WHAT COMMAND...: polls COMMAND every 0.2 s until it succeeds; fails once
# SECONDS have passed, naming WHAT. The daemons must stay alive meanwhile.
until_true() {
    local limit=$1 what=$2 pid deadline
    shift 2
    deadline=$((SECONDS + limit))
    while [ "$SECONDS" -le "$deadline" ]; do
        "$@" && return 0
        for pid in "$munged_pid" "$ctld_pid" "$slurmd_pid"; do
            [ -z "$pid" ] || kill -0 "$pid" 2>/dev/null || fail "a daemon (pid $pid) died while waiting for $what"
        done
        sleep 0.2
    done
    fail "$what: not within $limit s"
}

# A TCP port nobody listens on, for slurmctld and slurmd (a real cluster's 6817/6818 stay free).
free_port() {
    local port
    for _ in $(seq 50); do
        port=$((20000 + RANDOM % 30000))
        if ! (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then
            echo "$port"
            return 0
        fi
    done
    fail "no free TCP port found"
}

# munge: a fresh key, its own socket; as root (the key and socket are root's, in $state).
dd if=/dev/urandom bs=1 count=1024 of="$state/munge/munge.key" 2>/dev/null
chmod 400 "$state/munge/munge.key"
munge_socket=$state/munge/munge.socket
munged --foreground --key-file="$state/munge/munge.key" --socket="$munge_socket" \
    --pid-file="$state/munge/munged.pid" --log-file="$state/log/munged.log" --seed-file="$state/munge/seed" \
    >>"$state/log/munged.log" 2>&1 &
munged_pid=$!
# shellcheck disable=SC2016 # $1 of the inner shell
until_true 20 "munged answering on $munge_socket" \
    bash -c 'munge --socket="$1" --no-input 2>/dev/null | unmunge --socket="$1" >/dev/null 2>&1' _ "$munge_socket"

# A node with 6 CPUs (this machine may have 2 cores; config_overrides lets slurmd declare them):
# two tasks of 3 CPUs at once.
node=$(hostname -s)
ctld_port=$(free_port)
slurmd_port=$(free_port)
[ "$slurmd_port" != "$ctld_port" ] || slurmd_port=$((ctld_port + 1))
export SLURM_CONF=$state/slurm.conf
cat >"$SLURM_CONF" <<EOF
# test_slurm.sh: a private single-node cluster (no accounting)
ClusterName=auvmpctest
SlurmctldHost=$node(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$munge_socket
StateSaveLocation=$state/ctld
SlurmdSpoolDir=$state/spool
SlurmctldPidFile=$state/slurmctld.pid
SlurmdPidFile=$state/slurmd.pid
SlurmctldLogFile=$state/log/slurmctld.log
SlurmdLogFile=$state/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
TaskProlog=$state/task_prolog.sh
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
ReturnToService=2
SlurmdParameters=config_overrides
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
KillWait=5
NodeName=$node NodeAddr=127.0.0.1 CPUs=6 State=UNKNOWN
PartitionName=test Nodes=$node Default=YES MaxTime=INFINITE State=UP
EOF
# The hold: task 2 of an array waits here (running, its log open, before its shard starts)
# while the gate exists; bounded, so a failed test cannot leave it waiting.
gate=$state/hold-task-2
cat >"$state/task_prolog.sh" <<EOF
#!/bin/bash
if [ "\${SLURM_ARRAY_TASK_ID:-}" = 2 ] && [ -e $gate ]; then
    : >$state/held.\$SLURM_JOB_ID
    for ((i = 0; i < 1200; i++)); do
        [ -e $gate ] || exit 0
        sleep 0.1
    done
fi
EOF
chmod 755 "$state/task_prolog.sh"

# -D: in the foreground, as children of this script; their stderr repeats their log files.
slurmctld -D -f "$SLURM_CONF" >"$state/log/slurmctld.stderr" 2>&1 &
ctld_pid=$!
slurmd -D -f "$SLURM_CONF" >"$state/log/slurmd.stderr" 2>&1 &
slurmd_pid=$!
node_idle() {
    scontrol ping >/dev/null 2>&1 && [ "$(sinfo --noheader --nodes="$node" --format=%T 2>/dev/null)" = idle ]
}
until_true 60 "slurmctld up and node $node idle" node_idle
say "Slurm $(sinfo --version | awk '{print $2}') up: node $node idle, 6 CPUs ($((SECONDS - started)) s)"

# ---- The sweep, with task 2 held and cancelled ----
# Job ids and states from squeue (a finished job stays listed for MinJobAge, 300 s).
states_of() { squeue --noheader --states=all --jobs="$1" --format='%i %T' 2>/dev/null; }
state_of() { states_of "$1" | awk -v id="$1" '$1 == id { print $2 }'; }
all_ended() { # JOB...: every task of them over
    local list states
    list=$(IFS=,; echo "$*")
    states=$(states_of "$list" | awk '{ print $2 }')
    [ -n "$states" ] && ! grep -q -v -x -E "$ended" <<<"$states"
}

out=$state/cluster
dir=$out/exp1
sets=(--set experiment.seeds=2)
: >"$gate"
t0=$SECONDS
AUVCTL=$auvctl scripts/sweep_slurm.sh --config config/exp1.toml "${sets[@]}" --shards 3 --out "$out" \
    --sbatch "--time=00:10:00" >"$state/sweep.out" 2>&1 || { cat "$state/sweep.out" >&2; fail "sweep_slurm.sh failed"; }
cat "$state/sweep.out"
array=$(sed -n 's/.* as job array \([0-9][0-9]*\) .*/\1/p' "$state/sweep.out")
merge=$(sed -n 's/.* the merge as job \([0-9][0-9]*\) .*/\1/p' "$state/sweep.out")
[ -n "$array" ] && [ -n "$merge" ] || fail "no job ids in sweep_slurm.sh's output"
grep -q -F "then $dir/slurm/recover.sh" "$state/sweep.out" || fail "sweep_slurm.sh does not name recover.sh as the recovery"

for file in shards.sbatch merge.sbatch; do
    grep -q -x -F '#SBATCH --time=00:10:00' "$dir/slurm/$file" || fail "$file lacks the site option as '#SBATCH --time=00:10:00'"
done
grep -q -x -F '#SBATCH --cpus-per-task=3' "$dir/slurm/shards.sbatch" || fail "shards.sbatch does not ask for 3 CPUs (3 processes a loop, --jobs 1)"
[ -x "$dir/slurm/recover.sh" ] || fail "no executable $dir/slurm/recover.sh"

held_marker() { compgen -G "$state/held.*" >/dev/null; }
until_true 60 "task 2 of array $array held by the TaskProlog" held_marker
[ "$(state_of "${array}_2")" = RUNNING ] || fail "task ${array}_2 is held but not RUNNING: $(states_of "$array" | tr '\n' ' ')"

# recover.sh refuses while a task of the sweep is in the queue, and submits nothing.
before=$(squeue --noheader --states=all --format=%i | sort)
if "$dir/slurm/recover.sh" >"$state/refused.out" 2>&1; then
    cat "$state/refused.out" >&2
    fail "recover.sh went ahead while task ${array}_2 was running"
fi
grep -q "still in the queue: .*${array}_2 (RUNNING" "$state/refused.out" ||
    { cat "$state/refused.out" >&2; fail "recover.sh's refusal does not name the running task"; }
say "recover.sh refused while ${array}_2 ran: $(cat "$state/refused.out")"

scancel "${array}_2"
# shellcheck disable=SC2016 # $1 of the inner shell
until_true 60 "the first attempt of task 2 ended" bash -c '[ "$(squeue --noheader --states=all --jobs="$1" --format=%T)" = CANCELLED ]' _ "${array}_2"
rm -f "$gate"
until_true 120 "array $array and merge $merge ended" all_ended "$array" "$merge"
say "cancelled task ${array}_2 while it ran; the array and the merge ended ($((SECONDS - t0)) s): $(states_of "$array,$merge" | sort | tr '\n' ' ')"

for task in 1 3; do
    [ "$(state_of "${array}_$task")" = COMPLETED ] || fail "task ${array}_$task: $(state_of "${array}_$task"), not COMPLETED"
done
merge_state=$(state_of "$merge")
case "$merge_state" in CANCELLED | FAILED) ;; *) fail "merge $merge after a cancelled task: $merge_state, not CANCELLED" ;; esac
[ ! -e "$dir/latest" ] || fail "the merge wrote $dir/latest although task 2 was cancelled"
[ ! -e "$dir/shard-2-of-3" ] || fail "task 2 started its shard before it was cancelled"
[ -f "$dir/slurm/shard-2.$array.out" ] || fail "no log of task 2's first attempt: $dir/slurm/shard-2.$array.out"

# A task killed during a loop leaves that loop without summary.json: so here, shard 3's last.
last=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["loops"][-1])' "$dir/shard-3-of-3/shard.json")
[ -f "$dir/shard-3-of-3/runs/$last/summary.json" ] || fail "shard 3's loop $last did not finish"
rm "$dir/shard-3-of-3/runs/$last/summary.json"

# ---- The recovery, as sweep_slurm.sh names it ----
"$dir/slurm/recover.sh" --dry-run >"$state/dry.out" 2>&1 || { cat "$state/dry.out" >&2; fail "recover.sh --dry-run failed"; }
cat "$state/dry.out"
grep -q "shard 2/3 is not finished: $dir/shard-2-of-3 is missing" "$state/dry.out" || fail "recover.sh --dry-run does not find shard 2 missing"
grep -q -F "shard 3/3 is not finished: 1 of its 8 loop(s) without runs/<loop>/summary.json (the first: runs/$last)" "$state/dry.out" ||
    fail "recover.sh --dry-run does not find shard 3's unfinished loop"
grep -q -F "would submit: sbatch --parsable --array=2,3 $dir/slurm/shards.sbatch" "$state/dry.out" || fail "recover.sh --dry-run would not resubmit tasks 2 and 3"
grep -q -F "would submit: sbatch --parsable --dependency=afterok:ARRAY_JOB_ID --kill-on-invalid-dep=yes $dir/slurm/merge.sbatch" "$state/dry.out" ||
    fail "recover.sh --dry-run would not submit the merge after them"
[ "$(squeue --noheader --states=all --format=%i | sort)" = "$before" ] || fail "recover.sh --dry-run (or its refusal) submitted a job"

t0=$SECONDS
"$dir/slurm/recover.sh" >"$state/recover.out" 2>&1 || { cat "$state/recover.out" >&2; fail "recover.sh failed"; }
cat "$state/recover.out"
array2=$(sed -n 's/.* as job array \([0-9][0-9]*\) .*/\1/p' "$state/recover.out")
merge2=$(sed -n 's/.* the merge as job \([0-9][0-9]*\) .*/\1/p' "$state/recover.out")
[ -n "$array2" ] && [ -n "$merge2" ] || fail "no job ids in recover.sh's output"
until_true 120 "recovered array $array2 and merge $merge2 ended" all_ended "$array2" "$merge2"
say "recovered: $(states_of "$array2,$merge2" | sort | tr '\n' ' ')($((SECONDS - t0)) s)"
for job in "${array2}_2" "${array2}_3" "$merge2"; do
    [ "$(state_of "$job")" = COMPLETED ] || fail "job $job: $(state_of "$job"), not COMPLETED"
done
[ -z "$(states_of "${array2}_1")" ] || fail "recover.sh resubmitted the finished shard 1"
for log in "shard-2.$array.out" "shard-2.$array2.out" "shard-3.$array.out" "shard-3.$array2.out" "shard-1.$array.out" "merge.$merge2.out"; do
    [ -f "$dir/slurm/$log" ] || fail "no log $dir/slurm/$log (one per attempt)"
done
grep -q "shard 2/3" "$dir/slurm/shard-2.$array2.out" || fail "shard-2.$array2.out is not task 2's log"
grep -q "CANCELLED" "$dir/slurm/shard-2.$array.out" || fail "shard-2.$array.out does not say the first attempt was cancelled"
[ -f "$dir/latest/report.md" ] || fail "no $dir/latest/report.md after the recovery"

# After the recovery every shard is finished: recover.sh would submit the merge only.
"$dir/slurm/recover.sh" --dry-run >"$state/dry2.out" 2>&1 || { cat "$state/dry2.out" >&2; fail "recover.sh --dry-run after the recovery failed"; }
if ! grep -q "all 3 shards are finished: only the merge is submitted" "$state/dry2.out" ||
    ! grep -q -F "would submit: sbatch --parsable $dir/slurm/merge.sbatch" "$state/dry2.out"; then
    cat "$state/dry2.out" >&2
    fail "recover.sh --dry-run with every shard finished would not submit the merge alone"
fi

# ---- The merge against one unsharded run ----
t0=$SECONDS
"$auvctl" exp --config config/exp1.toml "${sets[@]}" --out "$state/single" --quiet >"$state/single.out" 2>&1 ||
    { cat "$state/single.out" >&2; fail "the unsharded auvctl exp failed"; }
single=$state/single/exp1/latest
merged=$dir/latest
ls "$single/runs" >"$state/single.runs"
ls "$merged/runs" >"$state/merged.runs"
cmp -s "$state/single.runs" "$state/merged.runs" || fail "the merge's runs are not the unsharded run's: $(diff "$state/single.runs" "$state/merged.runs" | head -5 | tr '\n' ' ')"
count=$(wc -l <"$state/single.runs")
[ "$count" = 24 ] || fail "$count runs, expected 24 (exp1, 2 seeds)"
while read -r run; do
    cmp -s "$single/runs/$run/trajectory.csv" "$merged/runs/$run/trajectory.csv" || fail "runs/$run/trajectory.csv differs from the unsharded run's"
done <"$state/single.runs"
cmp -s "$single/config.toml" "$merged/config.toml" || fail "config.toml differs from the unsharded run's"
python3 - "$single/summary.json" "$merged/summary.json" <<'EOF' || fail "summary.json's metrics differ from the unsharded run's"
import json, sys

def numbers(v):
    """summary.json without what the machine measures (tests/sweeps.rs: numbers(_, true))."""
    if isinstance(v, dict):
        return {k: numbers(x) for k, x in v.items() if k not in ("timing", "runtime_us")}
    if isinstance(v, list):
        return [numbers(x) for x in v]
    return v

single, merged = (numbers(json.load(open(p))) for p in sys.argv[1:3])
if json.dumps(single, sort_keys=True) != json.dumps(merged, sort_keys=True):
    sys.exit("summary.json: the metrics differ")
EOF
grep -q "Merged from 3 shards" "$merged/report.md" || fail "the merged report.md does not say it was merged from 3 shards"
say "merged == unsharded: $count runs, every trajectory.csv byte-identical, config.toml identical, summary.json's metrics equal ($((SECONDS - t0)) s)"
say "passed ($((SECONDS - started)) s)"
