"""Fixtures of the vega_bench tests: shards made by the `vega` CLI.

The CLI binary is `$VEGA_BIN`, else `target/release/vega` of the repository (scripts/test.sh builds it
first). Without it the tests that need shards skip with a message, and fail when `CI=true`.
`VEGA_TEST_SHARDS=DIR` points the tests at ready-made shards instead (development only; the CLI
comparisons still need the binary).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from typing import List

import pytest

REPO = Path(__file__).resolve().parents[2]
IN_CI = os.environ.get("CI", "").lower() == "true"
SEED = 5


def skip_or_fail(message: str) -> None:
    """Skips the test with `message`, or fails it in CI (where everything must be present)."""
    if IN_CI:
        pytest.fail(f"{message} (CI=true: required)")
    pytest.skip(message)


def vega_bin_path() -> Path:
    env = os.environ.get("VEGA_BIN")
    return Path(env) if env else REPO / "target" / "release" / "vega"


@pytest.fixture(scope="session")
def vega_bin() -> Path:
    """The `vega` CLI binary."""
    p = vega_bin_path()
    if not (p.is_file() and os.access(p, os.X_OK)):
        skip_or_fail(f"the vega CLI is not built ({p}); run `cargo build --release` or set VEGA_BIN")
    return p


def run_vega(vega_bin: Path, *args: str) -> str:
    """Runs the CLI and returns its stdout (the test fails with stderr on a non-zero exit)."""
    r = subprocess.run([str(vega_bin), *args], capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        pytest.fail(f"vega {' '.join(args)} exited {r.returncode}:\n{r.stderr}")
    return r.stdout


def generated_shards(tmp_path_factory: pytest.TempPathFactory, name: str, frames: int, per_shard: int) -> Path:
    """`vega generate --source synthetic --frames FRAMES --frames-per-shard PER_SHARD --seed 5` into a
    fresh directory (skips, or fails in CI, without the CLI)."""
    p = vega_bin_path()
    if not (p.is_file() and os.access(p, os.X_OK)):
        skip_or_fail(f"the vega CLI is not built ({p}); run `cargo build --release` or set VEGA_BIN")
    out = tmp_path_factory.mktemp(name)
    run_vega(p, "generate", "--source", "synthetic", "--frames", str(frames), "--frames-per-shard", str(per_shard),
             "--seed", str(SEED), "--out", str(out), "--quiet")
    return out


@pytest.fixture(scope="session")
def shard_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory of shards: `vega generate --source synthetic --frames 4 --frames-per-shard 2 --seed 5`."""
    ready = os.environ.get("VEGA_TEST_SHARDS")
    if ready:
        return Path(ready)
    return generated_shards(tmp_path_factory, "bench", 4, 2)


@pytest.fixture(scope="session")
def chunked_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One shard of 30 frames: several 4 MiB chunks (about 10 frames each)."""
    return generated_shards(tmp_path_factory, "chunked", 30, 30)


@pytest.fixture(scope="session")
def shard_files(shard_dir: Path) -> List[Path]:
    files = sorted(shard_dir.glob("shard-*.mcap"))
    assert files, f"no shards in {shard_dir}"
    return files


@pytest.fixture()
def scratch(tmp_path: Path) -> Path:
    return tmp_path


def copy_shard(src: Path, dst_dir: Path) -> Path:
    dst_dir.mkdir(parents=True, exist_ok=True)
    dst = dst_dir / src.name
    shutil.copyfile(src, dst)
    return dst
