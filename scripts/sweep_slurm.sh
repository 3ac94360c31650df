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
# some tasks only still cuts the same N shards. Each task writes DIR/<name>/shard-<I>-of-<N>/;
# a task run again continues its shard. The merge job writes DIR/<name>/<timestamp>/
# (DIR/<name>/latest points at it) with the report.
#
# CPUs: each task asks for 3·J CPUs (--jobs J loops at once, default 1, which keeps each loop's
# latency free of the others' load): every loop of `auvctl exp` runs as three processes —
# plant, estimator and controller (an experiment's loops have one controller and no standbys).
#
# Files, in DIR/<name>/slurm/: shards.sbatch (the array) and merge.sbatch, both holding the
# --sbatch site options as #SBATCH lines (e.g. "--partition=short --time=02:00:00
# --account=proj"; each one word, --name=value or -xVALUE), so that any plain resubmission
# keeps them; recover.sh, which after a failed or cancelled task resubmits exactly the shards
# that are not finished (read from their directories, not from Slurm's accounting) and the
# merge after them (see its header); the logs, one per attempt: shard-<I>.<array job>.out and
# merge.<job>.out. DIR, FILE and auvctl must be on a file system the compute nodes share, at
# the same paths. --dry-run prints the batch scripts and the sbatch commands instead, writing
# and submitting nothing. AUVCTL=path uses that build instead of building one (a dry run
# builds nothing either).
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
me=sweep_slurm
# shellcheck source=scripts/sweep_common.sh
source "$repo/scripts/sweep_common.sh"

usage() {
    sed -n '5,6p' "$0" | sed 's/^# \{0,3\}//' >&2
}

# Processes of one loop of `auvctl exp` (plant, estimator, controller): the CPUs a task asks
# for per loop it runs at once.
processes_per_loop=3

# Checks that every word of "$2" (the options given as $1) is an sbatch option this script
# does not set itself; dies naming the first that is not. Copied into recover.sh.
check_sbatch_options() {
    local given=$1 word name re='^(-[A-Za-z]|--[A-Za-z][A-Za-z0-9-]*(=.*)?$)'
    local -a words
    read -ra words <<<"$2"
    for word in ${words[@]+"${words[@]}"}; do
        if ! [[ "$word" =~ $re ]]; then
            die "${given:+$given: }'$word' is not an sbatch option: give each as one word, --name=value or -xVALUE (e.g. --partition=short --time=02:00:00)"
        fi
        name=${word%%=*}
        [[ "$name" == --* ]] || name=${name:0:2}
        case "$name" in
            --array | -a | --cpus-per-task | -c | --output | -o | --error | -e | --dependency | -d | \
                --kill-on-invalid-dep | --parsable | --wrap)
                die "${given:+$given: }'$word': $name is the sweep's own (the array of shards, 3 CPUs a loop, a log per attempt, the merge's dependency)" ;;
        esac
    done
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
check_sbatch_options --sbatch "$extra"
read -ra site <<<"$extra"
if [ "$dry_run" = 0 ] && ! command -v sbatch >/dev/null; then
    die "sbatch is not on PATH: run this on a Slurm login node (or use --dry-run to see the batch scripts)"
fi

# Absolute paths: the tasks run on other machines, in another working directory.
resolve_paths
abs_out=$out
[[ "$abs_out" = /* ]] || abs_out=$PWD/$out

name=$(experiment_name)

dir=$abs_out/$name
# Slurm reads #SBATCH --output=PATH up to the first blank and expands % in it.
[[ "$dir" =~ [[:space:]%] ]] && die "--out $out: $dir holds a blank or a %, which Slurm's --output=PATH cannot hold"
array=1-$shards${max_running:+%$max_running}
cpus=$((jobs * processes_per_loop))
width=${#shards}
q() { printf '%q ' "$@"; }

# The site options as #SBATCH lines, each after a newline (nothing without them).
site_lines() {
    local option
    for option in ${site[@]+"${site[@]}"}; do
        printf '\n#SBATCH %s' "$option"
    done
}

shards_script() {
    cat <<EOF
#!/bin/bash
# auvmpc: experiment '$name', shard \$SLURM_ARRAY_TASK_ID of $shards (written by scripts/sweep_slurm.sh)
# $cpus CPUs: $jobs loop(s) at once, each three processes (plant, estimator, controller).
#SBATCH --job-name=auvmpc-$name
#SBATCH --array=$array
#SBATCH --cpus-per-task=$cpus
#SBATCH --output=$dir/slurm/shard-%${width}a.%A.out$(site_lines)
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
#SBATCH --output=$dir/slurm/merge.%j.out$(site_lines)
set -euo pipefail
exec $(printf '%q' "$auvctl") exp merge $(printf '%q' "$dir")/shard-*-of-$shards --out $(printf '%q' "$abs_out")
EOF
}

recover_script() {
    cat <<EOF
#!/bin/bash
# auvmpc: recovery of experiment '$name' in $shards shards (written by scripts/sweep_slurm.sh).
#
#   $dir/slurm/recover.sh [--dry-run] [SBATCH OPTION ...]
#
# Finds the shards that are not finished — ../shard-<I>-of-$shards/ missing, or one of the loops
# its shard.json lists without runs/<loop>/summary.json (what \`auvctl exp merge\` needs) —
# resubmits exactly those tasks (sbatch --array=I,J,... shards.sbatch; the site options are its
# #SBATCH lines), then the merge with --dependency=afterok:<that array> --kill-on-invalid-dep=yes.
# Every shard finished: the merge only. Refused while a job of this sweep (shards.sbatch or
# merge.sbatch here) is still in squeue, pending or running, so that nothing runs twice. SBATCH
# OPTIONs go to both sbatch commands, over the files' (e.g. --time=04:00:00 after a timeout).
# --dry-run prints what it would submit and submits nothing. Exit 2: refused, nothing submitted.
set -euo pipefail
me=recover
dir=$(printf '%q' "$dir")
shards=$shards
width=$width
max_running=$(printf '%q' "$max_running")
auvctl=$(printf '%q' "$auvctl")
site=($(q ${site[@]+"${site[@]}"}))  # already #SBATCH lines of shards.sbatch and merge.sbatch

die() {
    echo "\$me: \$*" >&2
    exit 2
}
$(declare -f check_sbatch_options)
EOF
    cat <<'EOF'

# The loops a shard.json lists (its "loops": [...]), one a line; fails if it cannot read them.
loops_of() {
    local text list item re='"loops":[[:space:]]*\[([^]]*)\]'
    local -a items
    text=$(tr -d '\n' <"$1") || return 1
    [[ "$text" =~ $re ]] || return 1
    list=${BASH_REMATCH[1]}
    IFS=, read -ra items <<<"$list"
    [ ${#items[@]} -gt 0 ] || return 1
    for item in "${items[@]}"; do
        item=${item//[[:space:]]/}
        item=${item#\"}
        item=${item%\"}
        [[ "$item" =~ ^[A-Za-z0-9._-]+$ ]] || return 1
        echo "$item"
    done
}

dry_run=0
extra=()
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) dry_run=1 ;;
        -h | --help) sed -n '4,13p' "$0" | sed 's/^# \{0,3\}//'; exit 0 ;;
        *) check_sbatch_options "" "$1"; extra+=("$1") ;;
    esac
    shift
done
for file in "$dir/slurm/shards.sbatch" "$dir/slurm/merge.sbatch"; do
    [ -f "$file" ] || die "$file is missing: run scripts/sweep_slurm.sh again to write it"
done
[ -x "$auvctl" ] || die "$auvctl (which the tasks run) is missing or not executable: build it there again"
[ "$dry_run" = 1 ] || command -v sbatch >/dev/null || die "sbatch is not on PATH: run this on a Slurm login node"

# A job of this sweep still queued, starting, running or completing: wait for it.
if command -v squeue >/dev/null; then
    queue=$(squeue --noheader --user="$(id -un)" --states=all --format='%i %T %o') ||
        die "squeue failed (above): cannot tell whether a task of this sweep is still queued or running"
    active=()
    while read -r id state command; do
        case "$command" in "$dir/slurm/shards.sbatch" | "$dir/slurm/merge.sbatch") ;; *) continue ;; esac
        case "$state" in
            COMPLETED | CANCELLED | FAILED | TIMEOUT | NODE_FAIL | PREEMPTED | OUT_OF_MEMORY | BOOT_FAIL | DEADLINE) ;;
            *) active+=("$id ($state, $(basename "$command"))") ;;
        esac
    done <<<"$queue"
    if [ ${#active[@]} -gt 0 ]; then
        die "not now: ${#active[@]} job(s) of this sweep are still in the queue: ${active[*]}; wait until they have ended (squeue -u $(id -un)), or scancel them, then run this again"
    fi
elif [ "$dry_run" = 1 ]; then
    echo "$me: squeue is not on PATH: not checked whether a task of this sweep is still queued or running" >&2
else
    die "squeue is not on PATH: run this on a Slurm login node"
fi

# The shards that are not finished, from their directories.
unfinished=()
for ((i = 1; i <= shards; i++)); do
    shard_dir=$dir/shard-$(printf '%0*d' "$width" "$i")-of-$shards
    if [ ! -d "$shard_dir" ]; then
        why="$shard_dir is missing"
    elif ! loops=$(loops_of "$shard_dir/shard.json" 2>/dev/null); then
        why="$shard_dir/shard.json is missing or lists no loops"
    else
        total=0 missing=0 first=""
        while read -r loop; do
            total=$((total + 1))
            if [ ! -f "$shard_dir/runs/$loop/summary.json" ]; then
                missing=$((missing + 1))
                first=${first:-$loop}
            fi
        done <<<"$loops"
        [ "$missing" -gt 0 ] || continue
        why="$missing of its $total loop(s) without runs/<loop>/summary.json (the first: runs/$first)"
    fi
    echo "$me: shard $i/$shards is not finished: $why"
    unfinished+=("$i")
done

# A command as one line to copy: each word as it is, or quoted where the shell needs it.
show() {
    local word line=""
    for word in "$@"; do
        [[ "$word" =~ ^[A-Za-z0-9_./=:,%+@-]+$ ]] || word=$(printf '%q' "$word")
        line+="${line:+ }$word"
    done
    echo "$line"
}
[ ${#site[@]} -eq 0 ] || echo "$me: site options (the files' #SBATCH lines): ${site[*]}"
merge_cmd=(sbatch --parsable ${extra[@]+"${extra[@]}"})
if [ ${#unfinished[@]} -eq 0 ]; then
    echo "$me: all $shards shards are finished: only the merge is submitted"
    [ ! -e "$dir/latest" ] || echo "$me: note: $dir/latest exists already; the merge writes a new $dir/<timestamp>/ and points latest at it"
    merge_cmd+=("$dir/slurm/merge.sbatch")
    if [ "$dry_run" = 1 ]; then
        echo "$me: would submit: $(show "${merge_cmd[@]}")"
        exit 0
    fi
    merge_id=$("${merge_cmd[@]}")
    merge_id=${merge_id%%;*}
    echo "$me: submitted the merge as job $merge_id (log $dir/slurm/merge.$merge_id.out); the report will be $dir/latest/report.md"
    exit 0
fi

list=$(IFS=,; echo "${unfinished[*]}")
shards_cmd=(sbatch --parsable "--array=$list${max_running:+%$max_running}" ${extra[@]+"${extra[@]}"} "$dir/slurm/shards.sbatch")
merge_cmd+=(--dependency=afterok:ARRAY_JOB_ID --kill-on-invalid-dep=yes "$dir/slurm/merge.sbatch")
if [ "$dry_run" = 1 ]; then
    echo "$me: would submit: $(show "${shards_cmd[@]}")"
    echo "$me: would submit: $(show "${merge_cmd[@]}") (ARRAY_JOB_ID: the first one's job id)"
    exit 0
fi
array_id=$("${shards_cmd[@]}")
array_id=${array_id%%;*}
echo "$me: resubmitted shard(s) $list of $shards as job array $array_id (logs $dir/slurm/shard-<I>.$array_id.out)"
merge_cmd=("${merge_cmd[@]/ARRAY_JOB_ID/$array_id}")
if ! merge_id=$("${merge_cmd[@]}"); then
    echo "$me: the merge could not be submitted (above); once array $array_id has succeeded: sbatch $dir/slurm/merge.sbatch" >&2
    exit 1
fi
merge_id=${merge_id%%;*}
echo "$me: submitted the merge as job $merge_id (after all of $array_id succeed; log $dir/slurm/merge.$merge_id.out); the report will be $dir/latest/report.md"
echo "$me: should a task fail again: fix its cause, then run $dir/slurm/recover.sh again"
EOF
}

# The site options also on the command line (as the files have them).
submit_shards=(sbatch --parsable ${site[@]+"${site[@]}"} "$dir/slurm/shards.sbatch")
submit_merge=(sbatch --parsable ${site[@]+"${site[@]}"} --dependency=afterok:ARRAY_JOB_ID --kill-on-invalid-dep=yes "$dir/slurm/merge.sbatch")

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
    echo "# and $dir/slurm/recover.sh written beside them: after a failed or cancelled task it"
    echo "# resubmits the shards that are not finished, then the merge after them"
    exit 0
fi

mkdir -p "$dir/slurm"
shards_script >"$dir/slurm/shards.sbatch"
merge_script >"$dir/slurm/merge.sbatch"
recover_script >"$dir/slurm/recover.sh"
chmod +x "$dir/slurm/recover.sh"
array_id=$("${submit_shards[@]}")
array_id=${array_id%%;*}
submit_merge=("${submit_merge[@]/ARRAY_JOB_ID/$array_id}")
merge_id=$("${submit_merge[@]}")
merge_id=${merge_id%%;*}
echo "sweep_slurm: submitted the shards as job array $array_id ($array, $cpus CPUs each) and the merge as job $merge_id (after all succeed)"
echo "sweep_slurm: logs in $dir/slurm/ (shard-<I>.$array_id.out, merge.$merge_id.out); the report will be $dir/latest/report.md"
echo "sweep_slurm: a failed or cancelled task: fix its cause, then $dir/slurm/recover.sh (--dry-run shows what it resubmits)"
