"""Missing, truncated and corrupt shards are Python exceptions (VegaError, an OSError) naming the path and
the reason — never a crash."""

from __future__ import annotations

import os
from pathlib import Path
from typing import List

import numpy as np
import pytest

import vega_bench
from conftest import copy_shard


def test_missing_path(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "shard-00000.mcap"
    with pytest.raises(vega_bench.VegaError) as ei:
        vega_bench.open(missing)
    e = ei.value
    assert isinstance(e, OSError)
    assert str(missing) in str(e) and e.path == str(missing)
    assert "No such file" in e.reason and e.errno == 2


def test_empty_directory(tmp_path: Path) -> None:
    with pytest.raises(vega_bench.VegaError, match="no shard") as ei:
        vega_bench.open(tmp_path)
    assert ei.value.path == str(tmp_path)


def test_not_an_mcap_file(tmp_path: Path) -> None:
    p = tmp_path / "shard-00000.mcap"
    p.write_bytes(b"this is not an MCAP file at all, just some text" * 10)
    with pytest.raises(vega_bench.VegaError) as ei:
        vega_bench.open(p)
    assert str(p) in str(ei.value) and "magic" in ei.value.reason


@pytest.mark.parametrize("keep", [0.5, 0.99, 0.0])
def test_truncated_shard(shard_files: List[Path], tmp_path: Path, keep: float) -> None:
    p = copy_shard(shard_files[0], tmp_path)
    size = p.stat().st_size
    with open(p, "r+b") as f:
        f.truncate(int(size * keep))
    with pytest.raises(vega_bench.VegaError) as ei:
        vega_bench.open(p)
    msg = str(ei.value)
    assert str(p) in msg and ei.value.path == str(p)
    assert "truncated" in msg or "bytes" in msg
    # A directory holding the truncated shard fails the same way.
    with pytest.raises(vega_bench.VegaError, match=str(p)):
        vega_bench.open(tmp_path)


def test_corrupt_chunk_fails_on_read(shard_files: List[Path], tmp_path: Path) -> None:
    """Flipped bytes inside the data (after the indexes were checked) surface when the frame is read."""
    p = copy_shard(shard_files[0], tmp_path)
    data = bytearray(p.read_bytes())
    # Damage the middle of the data section, where the compressed chunks are.
    mid = len(data) // 3
    for i in range(mid, mid + 64):
        data[i] ^= 0xFF
    p.write_bytes(bytes(data))
    try:
        bench = vega_bench.open(p)
    except vega_bench.VegaError as e:  # the damage hit an index: also fine, as long as it names the file
        assert str(p) in str(e)
        return
    with pytest.raises(vega_bench.VegaError) as ei:
        for f in bench:
            _ = f.rgb
        bench.verify()
    assert str(p) in str(ei.value)


def test_duplicate_frames_in_a_directory(shard_files: List[Path], tmp_path: Path) -> None:
    p = copy_shard(shard_files[0], tmp_path)
    os.link(p, tmp_path / "shard-99999.mcap")
    with pytest.raises(vega_bench.VegaError, match="frame"):
        vega_bench.open(tmp_path)


def test_bad_predictions_file(shard_dir: Path, tmp_path: Path) -> None:
    p = tmp_path / "preds.jsonl"
    p.write_text('{"frame_id": 0, "goal_index": 0, "points": [[0, 0]]}\n{"frame_id": 0, "goal_index": "x"}\n')
    with pytest.raises(vega_bench.VegaError) as ei:
        vega_bench.evaluate(shard_dir, p)
    assert str(p) in str(ei.value) and ":2:" in str(ei.value)
    with pytest.raises(vega_bench.VegaError, match="No such file"):
        vega_bench.read_predictions(tmp_path / "missing.jsonl")


def test_bad_prediction_values(shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    fid = bench.frame_ids[0]
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        vega_bench.evaluate(bench, {(fid, 0): np.zeros((5, 3))})
    with pytest.raises(ValueError, match="modality"):
        vega_bench.evaluate(bench, [(fid, 0, "image", np.zeros((5, 2)))])
    with pytest.raises(ValueError, match="second prediction"):
        vega_bench.evaluate(bench, [(fid, 0, np.zeros((5, 2))), (fid, 0, "wp", np.zeros((5, 2)))])
    with pytest.raises(ValueError):
        vega_bench.evaluate(bench, [(fid, -1, np.zeros((5, 2)))])
