#!/usr/bin/env bash
# Runs an experiment as N shards with GNU parallel — on this machine's job slots, or on other
# machines over ssh (--sshlogin) — then merges them into one experiment directory, as if
# `auvctl exp` had run it in one piece.
#
#   scripts/sweep_parallel.sh --config FILE --shards N [--slots S] [--sshlogin LOGINS]
#                             [--jobs J] [--out DIR] [--set key=value ...] [--dry-run]
#
# Each shard is `auvctl exp --config FILE --shard I/N --out DIR` (into
# DIR/<name>/shard-<I>-of-<N>/); then `auvctl exp merge` writes DIR/<name>/<timestamp>/ with
# the report (DIR/<name>/latest points at it). --slots S runs S shards at once per machine
# (default: the cores here); --jobs J is each shard's own loops at once (default 1, which
# keeps the latency measurements free of each other's load: with S slots on C cores, S·J ≤ C).
# --sshlogin is GNU parallel's (e.g. `4/node1,4/node2,:` — ':' is this machine): every machine
# must see FILE, DIR and auvctl at the same absolute paths (a shared file system) and run the
# same auvctl build. Running the script again continues: finished shards and loops are kept.
# AUVCTL=path/to/auvctl uses that build instead of building one. Exit: 0 merged, 2 usage or
# GNU parallel missing, otherwise the first failing shard's or the merge's code.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
me=sweep_parallel
# shellcheck source=scripts/sweep_common.sh
source "$repo/scripts/sweep_common.sh"

usage() {
    sed -n '6,7p' "$0" | sed 's/^# \{0,3\}//' >&2
}

config="" shards="" slots="" sshlogin="" jobs=1 out=runs dry_run=0
sets=()
while [ $# -gt 0 ]; do
    case "$1" in
        --config) config=${2:?--config needs a file}; shift 2 ;;
        --shards) shards=${2:?--shards needs a number}; shift 2 ;;
        --slots) slots=${2:?--slots needs a number}; shift 2 ;;
        --sshlogin) sshlogin=${2:?--sshlogin needs GNU parallel logins}; shift 2 ;;
        --jobs) jobs=${2:?--jobs needs a number}; shift 2 ;;
        --out) out=${2:?--out needs a directory}; shift 2 ;;
        --set) sets+=(--set "${2:?--set needs key=value}"); shift 2 ;;
        --dry-run) dry_run=1; shift ;;
        -h | --help) usage; exit 0 ;;
        *) usage; die "unknown argument '$1'" ;;
    esac
done
check_common_options
[ -z "$slots" ] || whole --slots "$slots"

if ! command -v parallel >/dev/null || ! parallel --version 2>/dev/null | grep -q "GNU parallel"; then
    die "GNU parallel is not installed (or 'parallel' is another program, e.g. moreutils'): \
install it with 'sudo apt-get install parallel' (Debian/Ubuntu), 'sudo dnf install parallel' (Fedora) \
or from https://www.gnu.org/software/parallel/, then run this again"
fi

# Absolute paths: the shards may run on other machines, in another working directory.
resolve_paths
[[ "$out" = /* ]] || out=$PWD/$out

name=$(experiment_name)

where=(--jobs "${slots:-$(nproc)}")
[ -z "$sshlogin" ] || where+=(--sshlogin "$sshlogin")
shard_cmd=("$auvctl" exp --config "$config" --shard "{}/$shards" --out "$out" --jobs "$jobs" --quiet "${sets[@]}")

if [ "$dry_run" = 1 ]; then
    echo "# the shards:"
    printf 'seq 1 %s | ' "$shards"
    printf '%q ' parallel "${where[@]}" --halt soon,fail=1 --line-buffer --tagstring 'shard {}' -q "${shard_cmd[@]}"
    echo
    echo "# then the merge:"
    printf '%q ' "$auvctl" exp merge "$out/$name/shard-*-of-$shards" --out "$out"
    echo
    exit 0
fi

echo "sweep_parallel: $name in $shards shards, ${slots:-$(nproc)} at a time${sshlogin:+ on $sshlogin}, into $out/$name/" >&2
status=0
seq 1 "$shards" |
    parallel "${where[@]}" --halt soon,fail=1 --line-buffer --tagstring 'shard {}' -q "${shard_cmd[@]}" || status=$?
if [ "$status" != 0 ]; then
    echo "sweep_parallel: a shard failed (exit $status; its message is above, tagged 'shard I'); the finished loops are kept — run this command again to continue" >&2
    exit "$status"
fi
# The glob is taken now that every shard directory exists.
merge_cmd=("$auvctl" exp merge "$out/$name"/shard-*-of-"$shards" --out "$out")
"${merge_cmd[@]}"
