#!/usr/bin/env bash
# The Python package (python/): a venv in target/pyenv with pinned maturin,
# numpy and pytest, a debug wheel (dev profile, built into target/ beside
# the Rust build; `pip install ./python` builds the release one), then
# pytest against the CLI that .ci/run has just built.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/pyenv

if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv" || {
        rm -rf "$venv"
        (apt-get update && apt-get install -y python3-venv) >/dev/null
        python3 -m venv "$venv"
    }
fi
"$venv/bin/pip" install --quiet maturin==1.16.0 numpy==2.4.6 pytest==9.2.0

# The CLI the tests compare against, built first: after the extension's
# build (which shares target/) cargo would compile the engine's units again.
# --all-targets, as .ci/run built it (a no-op there): a bin-only build
# unifies the dependencies' features differently and rebuilds them.
cargo build --all-targets

export PYO3_PYTHON="$PWD/$venv/bin/python" CARGO_TARGET_DIR="$PWD/target"
cargo fmt --manifest-path python/Cargo.toml -- --check
# Under .ci/run, clippy's wrapper (exported there) lints the Python crate
# as the wheel builds.
rm -rf target/wheels
(cd python && "../$venv/bin/maturin" build --quiet --profile dev -i "$PYO3_PYTHON" -o ../target/wheels)
"$venv/bin/pip" install --quiet --force-reinstall --no-deps target/wheels/autoselect-*.whl

AUTOSELECT_CLI="$PWD/target/debug/autoselect" "$venv/bin/python" -m pytest -q --basetemp "$PWD/target/pytest-tmp" python/tests
