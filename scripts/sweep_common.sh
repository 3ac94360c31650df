# Shared by scripts/sweep_slurm.sh and scripts/sweep_parallel.sh (sourced, not run): the checks
# of their common options, absolute paths (the shards may run on other machines, in another
# working directory), the auvctl build, and the experiment's name.
#
# The caller sets: me (its name, for messages), config, shards, jobs, dry_run, sets (array),
# repo; and defines usage.

die() {
    echo "$me: $*" >&2
    exit 2
}

# A whole number ≥ 1, or die naming the option.
whole() {
    [[ "$2" =~ ^[1-9][0-9]*$ ]] || die "$1 $2: expected a whole number ≥ 1"
}

check_common_options() {
    [ -n "$config" ] || { usage; die "--config FILE is required"; }
    [ -f "$config" ] || die "--config $config: no such file"
    [ -n "$shards" ] || { usage; die "--shards N is required"; }
    whole --shards "$shards"
    whole --jobs "$jobs"
}

# Sets config and auvctl to absolute paths; builds the release binaries unless AUVCTL names a
# build or this is a dry run with a build present.
resolve_paths() {
    config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")
    if [ -n "${AUVCTL:-}" ]; then
        auvctl=$(cd "$(dirname "$AUVCTL")" && pwd)/$(basename "$AUVCTL")
    else
        auvctl=$repo/target/release/auvctl
        if [ "$dry_run" = 0 ] || [ ! -x "$auvctl" ]; then
            echo "$me: building the release binaries (skipped when up to date)" >&2
            (cd "$repo" && cargo build --release --quiet --bins)
        fi
    fi
}

# Prints experiment.name of the resolved configuration (the shard directories are under it).
experiment_name() {
    local name
    name=$("$auvctl" config show --config "$config" "${sets[@]}" |
        awk '/^\[experiment\]$/ { e = 1; next } /^\[/ { e = 0 } e && $1 == "name" { gsub(/"/, "", $3); print $3; exit }')
    [ -n "$name" ] || die "cannot read experiment.name from '$auvctl config show --config $config'"
    echo "$name"
}
