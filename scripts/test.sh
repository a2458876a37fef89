#!/usr/bin/env bash
# The test command of the README: every Rust test of the workspace (one profile: release), then the Python
# tests. Python packages come from requirements-test.txt (installed here if missing).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check -r scripts/requirements-test.txt
cargo build --release --workspace --bins
cargo test --release --workspace
if [ -d python/tests ]; then
  python3 -m pytest -q python/tests
fi
