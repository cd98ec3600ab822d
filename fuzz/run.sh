#!/bin/sh
# Runs every fuzz target for SECONDS each, one after another, at low
# priority, and prints libFuzzer's execution count of each. Needs nightly
# and cargo-fuzz (`cargo install cargo-fuzz`); seeds with seed.sh first.
# Not part of CI. Usage: fuzz/run.sh SECONDS [TARGET...]; CARGO_TARGET_DIR,
# when set, is where the targets are built (default fuzz/target); RUNS, when
# set, also stops each target after that many executions.
set -eu
seconds=${1:?usage: fuzz/run.sh SECONDS [TARGET...]}
shift
here=$(cd "$(dirname "$0")" && pwd)
cd "$here"
[ -d corpus ] || ./seed.sh
targets=${*:-"kitti_text weights_step case_verify record_replay c_step"}
status=0
for target in $targets; do
    mkdir -p "corpus/$target" "artifacts/$target"
    log="artifacts/$target/last-run.log"
    # -rss_limit_mb: a run above 2 GB resident is a finding; single
    # allocations above it are too (libFuzzer's malloc limit defaults to it).
    if nice -n 10 cargo +nightly fuzz run \
        ${CARGO_TARGET_DIR:+--target-dir "$CARGO_TARGET_DIR"} \
        "$target" "corpus/$target" -- \
        -max_total_time="$seconds" ${RUNS:+-runs="$RUNS"} \
        -rss_limit_mb=2048 -timeout=10 \
        -artifact_prefix="artifacts/$target/" > "$log" 2>&1; then
        result=ok
    else
        result=FINDING
        status=1
    fi
    runs=$(grep -o 'Done [0-9]* runs in [0-9]* second' "$log" | tail -n 1 || true)
    echo "$target: $result (${runs:-no summary}; log $log)"
done
exit $status
