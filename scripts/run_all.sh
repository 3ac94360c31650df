#!/usr/bin/env bash
# Reruns the chapter's experiments end to end — every closed loop as plant, estimator and
# controller processes over iceoryx2 — and writes their reports beside the thesis's numbers.
#
#   scripts/run_all.sh exp1 | exp2 | all [auvctl exp flags: --jobs J, --out DIR, --set k=v, --quiet]
#
# exp1: Tables 3.2–3.6 and Figures 3.3–3.11 (config/exp1.toml); exp2: Table 3.7
# (config/exp2.toml). Reports go to runs/<exp>/<timestamp>/report.md (runs/<exp>/latest is the
# newest). The release binaries are built first if they are missing or stale.
set -euo pipefail
cd "$(dirname "$0")/.."

usage() {
    echo "usage: scripts/run_all.sh exp1|exp2|all [--jobs J] [--out DIR] [--set key=value ...] [--quiet]" >&2
}

case "${1:-}" in
    exp1 | exp2) experiments=("$1") ;;
    all) experiments=(exp1 exp2) ;;
    -h | --help)
        usage
        exit 0
        ;;
    *)
        usage
        exit 2
        ;;
esac
shift

echo "run_all: building the release binaries (skipped when up to date)" >&2
cargo build --release --quiet --bins

for experiment in "${experiments[@]}"; do
    echo "run_all: $experiment" >&2
    target/release/auvctl exp --config "config/$experiment.toml" "$@"
done
