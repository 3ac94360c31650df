#!/usr/bin/env bash
# Runs an experiment on a Slurm cluster: one job array with a task per shard, then a merge job
# that starts when every task has succeeded (--dependency=afterok on the array).
#
#   scripts/sweep_slurm.sh --config FILE --shards N [--max-running K] [--jobs J] [--out DIR]
#                          [--set key=value ...] [--sbatch "OPTIONS"] [--dry-run]
#
# Task I of the array (`--array=1-N`, or `1-N%K` with --max-running K) runs
# `auvctl exp --config FILE --shard env --out DIR`: Slurm's SLURM_ARRAY_TASK_ID is the shard
# number I (1-based), and the script exports AUVMPC_SHARD_COUNT=N so that a resubmission of
# some tasks only (`sbatch --array=4,7 DIR/<name>/slurm/shards.sbatch`) still cuts the same N
# shards. Each task asks for J CPUs (--jobs J, default 1: its loops one at a time, 3 processes
# each) and writes DIR/<name>/shard-<I>-of-<N>/; a task run again continues its shard. The
# merge job writes DIR/<name>/<timestamp>/ (DIR/<name>/latest points at it) with the report.
# DIR, FILE and auvctl must be on a file system the compute nodes share, at the same paths.
# The batch scripts are written to DIR/<name>/slurm/ and submitted with sbatch; --dry-run
# prints them (and the sbatch commands) instead, writing and submitting nothing. --sbatch adds
# options to both (e.g. "--partition=short --time=02:00:00 --account=proj"). AUVCTL=path uses
# that build instead of building one (a dry run builds nothing either).
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
me=sweep_slurm
# shellcheck source=scripts/sweep_common.sh
source "$repo/scripts/sweep_common.sh"

usage() {
    sed -n '5,6p' "$0" | sed 's/^# \{0,3\}//' >&2
}

config="" shards="" max_running="" jobs=1 out=runs dry_run=0 extra=""
sets=()
while [ $# -gt 0 ]; do
    case "$1" in
        --config) config=${2:?--config needs a file}; shift 2 ;;
        --shards) shards=${2:?--shards needs a number}; shift 2 ;;
        --max-running) max_running=${2:?--max-running needs a number}; shift 2 ;;
        --jobs) jobs=${2:?--jobs needs a number}; shift 2 ;;
        --out) out=${2:?--out needs a directory}; shift 2 ;;
        --set) sets+=(--set "${2:?--set needs key=value}"); shift 2 ;;
        --sbatch) extra=${2?--sbatch needs options}; shift 2 ;;
        --dry-run) dry_run=1; shift ;;
        -h | --help) usage; exit 0 ;;
        *) usage; die "unknown argument '$1'" ;;
    esac
done
check_common_options
[ -z "$max_running" ] || whole --max-running "$max_running"
if [ "$dry_run" = 0 ] && ! command -v sbatch >/dev/null; then
    die "sbatch is not on PATH: run this on a Slurm login node (or use --dry-run to see the batch scripts)"
fi

# Absolute paths: the tasks run on other machines, in another working directory.
resolve_paths
abs_out=$out
[[ "$abs_out" = /* ]] || abs_out=$PWD/$out

name=$(experiment_name)

dir=$abs_out/$name
array=1-$shards${max_running:+%$max_running}
q() { printf '%q ' "$@"; }

shards_script() {
    cat <<EOF
#!/bin/bash
# auvmpc: experiment '$name', shard \$SLURM_ARRAY_TASK_ID of $shards (written by scripts/sweep_slurm.sh)
#SBATCH --job-name=auvmpc-$name
#SBATCH --array=$array
#SBATCH --cpus-per-task=$jobs
#SBATCH --output=$dir/slurm/shard-%a.out
set -euo pipefail
export AUVMPC_SHARD_COUNT=$shards
exec $(q "$auvctl" exp --config "$config" --shard env --out "$abs_out" --jobs "$jobs" --quiet "${sets[@]}")
EOF
}

merge_script() {
    cat <<EOF
#!/bin/bash
# auvmpc: merge the $shards shards of experiment '$name' (written by scripts/sweep_slurm.sh)
#SBATCH --job-name=auvmpc-$name-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=$dir/slurm/merge.out
set -euo pipefail
exec $(printf '%q' "$auvctl") exp merge $(printf '%q' "$dir")/shard-*-of-$shards --out $(printf '%q' "$abs_out")
EOF
}

# shellcheck disable=SC2086 # --sbatch holds several options on purpose
submit_shards=(sbatch --parsable $extra "$dir/slurm/shards.sbatch")
# shellcheck disable=SC2086
submit_merge=(sbatch --parsable $extra --dependency=afterok:ARRAY_JOB_ID --kill-on-invalid-dep=yes "$dir/slurm/merge.sbatch")

if [ "$dry_run" = 1 ]; then
    echo "# $dir/slurm/shards.sbatch"
    shards_script
    echo
    echo "# $dir/slurm/merge.sbatch"
    merge_script
    echo
    echo "# submitted with (ARRAY_JOB_ID: the first command's job id):"
    q "${submit_shards[@]}"
    echo
    q "${submit_merge[@]}"
    echo
    exit 0
fi

mkdir -p "$dir/slurm"
shards_script >"$dir/slurm/shards.sbatch"
merge_script >"$dir/slurm/merge.sbatch"
array_id=$("${submit_shards[@]}")
array_id=${array_id%%;*}
submit_merge=("${submit_merge[@]/ARRAY_JOB_ID/$array_id}")
merge_id=$("${submit_merge[@]}")
merge_id=${merge_id%%;*}
echo "sweep_slurm: submitted the shards as job array $array_id ($array) and the merge as job $merge_id (after all succeed)"
echo "sweep_slurm: logs in $dir/slurm/; the report will be $dir/latest/report.md"
echo "sweep_slurm: a failed task: fix the cause, then 'sbatch --array=I $dir/slurm/shards.sbatch' and 'sbatch $dir/slurm/merge.sbatch'"
