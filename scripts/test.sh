#!/usr/bin/env bash
# The whole test command: formatting, lints, Rust tests, and the Python peer checks
# (DuckDB, pandas, pyarrow, plyfile, OpenCV) in a pinned venv this script creates.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo fmt --check"
cargo fmt --all --check
echo "== cargo clippy -D warnings"
cargo clippy --workspace --all-targets -- -D warnings
echo "== cargo test"
cargo test --workspace
echo "== python peer checks"
# `cargo test` built the binary for the integration tests; a separate `cargo build` would
# rebuild dependencies without the dev-dependency features (minutes in CI).
test -x target/debug/thermoflow
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --no-cache-dir --disable-pip-version-check -r tests/python/requirements.txt
THERMOFLOW_BIN="$PWD/target/debug/thermoflow" .venv/bin/python -m pytest -q tests/python
