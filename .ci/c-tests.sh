#!/usr/bin/env bash
# The C API under valgrind: builds the cdylib (dev profile: CI has just
# built it, and valgrind needs no speed), checks that the
# committed header matches a fresh cbindgen run, compiles examples/c/*.c with
# the system C compiler and runs both under
# `valgrind --leak-check=full --error-exitcode=1` (zero errors, zero
# definite or indirect leaks; see below for "possibly lost").
# Needs cbindgen (`cargo install cbindgen --locked`) and valgrind (apt).
set -euo pipefail
cd "$(dirname "$0")/.."
weights=${1:-weights/car_frame.safetensors}

command -v valgrind >/dev/null || { sudo apt-get install -y valgrind || apt-get install -y valgrind; }
# A debug build of cbindgen: it compiles in well under half the time of the
# release one and still reads the crate in about a second.
command -v cbindgen >/dev/null || cargo install cbindgen --locked --debug

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

cbindgen --quiet --config cbindgen.toml --crate autoselect --output "$tmp/autoselect.h"
if ! diff -u include/autoselect.h "$tmp/autoselect.h"; then
    echo "error: include/autoselect.h is stale; regenerate it with" >&2
    echo "  cbindgen --config cbindgen.toml --crate autoselect --output include/autoselect.h" >&2
    exit 1
fi

# --all-targets, as .ci/run built it: a lib-only build would unify the
# dependencies' features differently and rebuild them.
cargo build --all-targets
lib=target/debug
for example in track errors; do
    cc -std=c11 -Wall -Wextra -Werror -g "examples/c/$example.c" -Iinclude -L"$lib" \
        -lautoselect -lm -Wl,-rpath,"$PWD/$lib" -o "$tmp/$example"
    echo "== $example (valgrind)"
    # Definite and indirect leaks fail the run. Both examples give their
    # trackers a thread pool of their own, which autoselect_tracker_free
    # joins, so no worker thread outlives its tracker. "Possibly lost"
    # blocks are shown but not counted: crossbeam-epoch (under rayon) keeps
    # exited threads' records in a global list of tagged pointers, reclaimed
    # lazily, which valgrind reports as interior pointers.
    valgrind --quiet --leak-check=full --show-leak-kinds=definite,indirect,possible \
        --errors-for-leak-kinds=definite,indirect --error-exitcode=1 \
        "$tmp/$example" "$weights" > "$tmp/$example.out"
    tail -n 1 "$tmp/$example.out"
done
echo "C API: header current, examples clean under valgrind"
