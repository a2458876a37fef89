#!/usr/bin/env bash
# The test command of the README: every Rust test of the workspace (one profile: release), then the Python
# package's tests. Python packages come from scripts/requirements-*.txt and are installed here if missing;
# torch (a large download) installs in the background while Rust builds.
set -euo pipefail
cd "$(dirname "$0")/.."
pip() { python3 -m pip --disable-pip-version-check "$@"; }

pip install --quiet -r scripts/requirements-test.txt
torch_log=$(mktemp)
pip install --quiet -r scripts/requirements-torch.txt >"$torch_log" 2>&1 &
torch_pid=$!

# One build: `cargo test` also builds the `vega` binary the integration and Python tests run (a separate
# `cargo build` would compile the dependencies a second time with other unified features).
cargo test --release --workspace

if ! wait "$torch_pid"; then
  cat "$torch_log"
  echo "installing torch failed" >&2
  exit 1
fi
# The Python package, built by maturin from the same workspace (incremental after the build above).
pip install --quiet ./python
VEGA_BIN="$PWD/target/release/vega" python3 -m pytest -q python/tests
