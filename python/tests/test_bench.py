"""Reading shards: one shard or a directory, iteration order, random access, every field's shape and type."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import List

import numpy as np
import pytest

import vega_bench


def test_open_directory_and_single_shard(shard_dir: Path, shard_files: List[Path]) -> None:
    bench = vega_bench.open(shard_dir)
    assert len(bench) == sum(s["n_frames"] for s in bench.shards)
    assert len(bench) > 0
    ids = list(bench.frame_ids)
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    # Each shard alone holds its own frames, inside its range.
    union: List[int] = []
    for f in shard_files:
        one = vega_bench.open(f)
        (info,) = one.shards
        assert all(info["frame_start"] <= i < info["frame_end"] for i in one.frame_ids)
        union.extend(one.frame_ids)
    assert sorted(union) == ids
    # Accepted and rejected ids together cover the generated frame range.
    rejected = [r["frame_id"] for r in bench.rejects()]
    assert sorted(ids + rejected) == list(range(min(ids + rejected), min(ids + rejected) + len(ids) + len(rejected)))
    for r in bench.rejects():
        assert r["code"] and r["message"] and r["stage"]


def test_iteration_is_in_id_order_and_matches_random_access(shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    seen = [f.frame_id for f in bench]
    assert seen == list(bench.frame_ids)
    last = bench.frame_ids[-1]
    a, b = bench[last], bench.frame(last)
    assert a.frame_id == b.frame_id == last
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.esdf, b.esdf)
    assert last in bench and (max(bench.frame_ids) + 1000) not in bench and "x" not in bench
    with pytest.raises(KeyError):
        bench[max(bench.frame_ids) + 1000]
    with pytest.raises(KeyError):
        bench[-1]
    with pytest.raises(TypeError):
        bench["0"]  # type: ignore[index]


def test_frame_fields(shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    f = bench[bench.frame_ids[0]]
    assert f.rgb is not None and f.rgb.dtype == np.uint8 and f.rgb.shape == (f.height, f.width, 3)
    assert f.rgb.std() > 0  # a real decoded image, not a blank buffer
    nx, ny = f.grid_shape
    assert f.esdf is not None and f.esdf.dtype == np.float32 and f.esdf.shape == (nx, ny)
    assert f.classes is not None and f.classes.dtype == np.uint8 and f.classes.shape == (nx, ny)
    assert f.axis_order == "xy"
    assert set(np.unique(f.classes)) <= {0, 1, 2}
    # Signed ESDF: positive on free cells, negative on occupied and unknown ones.
    assert (f.esdf[f.classes == 0] > 0).all() and (f.esdf[f.classes != 0] < 0).all()
    assert f.counts == (int((f.classes == 0).sum()), int((f.classes == 1).sum()), int((f.classes == 2).sum()))
    assert f.resolution > 0 and len(f.origin) == 2
    x0, x1, y0, y1 = f.extent
    assert x1 - x0 == pytest.approx(nx * f.resolution) and y1 - y0 == pytest.approx(ny * f.resolution)
    assert len(f.plane.normal) == 3 and abs(np.linalg.norm(f.plane.normal) - 1.0) < 1e-6
    assert f.camera_height == f.leveling.camera_height > 0
    assert isinstance(f.pitch, float) and isinstance(f.roll, float)
    assert f.leveling.rotation.shape == (3, 3)
    assert len(f.intrinsics) == 4
    assert f.goals and [g.index for g in f.goals] == list(range(len(f.goals)))
    for g in f.goals:
        assert g.kind in ("object", "free_space")
        if g.kind == "object":
            assert g.label and g.box is not None and "wp" in g.modalities
            x1b, y1b, x2b, y2b = g.box
            assert x2b >= x1b and y2b >= y1b
        else:
            assert g.modalities == ("wp",) and g.label is None and g.box is None
        t = g.trajectory
        assert t is not None and t.goal_index == g.index and f.trajectory(g.index) is t
        assert t.path.dtype == np.float32 and t.path.shape == (501, 2)
        assert t.poses.shape == (t.controls.shape[0] + 1, 3) and t.controls.shape[1] == 2
        assert t.dt == pytest.approx(0.05) and t.path_dt == pytest.approx(0.01)
        assert np.allclose(t.path[0], 0.0) and np.allclose(t.poses[0], 0.0)
        assert isinstance(t.reached, bool) and isinstance(t.collision_free, bool)
        assert np.isfinite(t.cost) and np.isfinite(t.min_clearance)
    with pytest.raises(KeyError):
        f.goal(len(f.goals) + 5)


def test_arrays_are_rust_buffers_not_copies(shard_dir: Path) -> None:
    """Arrays are the Rust Vecs handed over (their base is the Rust container), not numpy copies."""
    bench = vega_bench.open(shard_dir)
    f = bench[bench.frame_ids[0]]
    for a in (f.rgb, f.esdf, f.classes, f.trajectories[0].path, f.trajectories[0].poses):
        assert a is not None and not a.flags.owndata
        assert type(a.base).__name__ == "PySliceContainer", type(a.base)
        assert a.flags.c_contiguous


def test_read_options(shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    fid = bench.frame_ids[0]
    f = bench.frame(fid, image="jpeg", grids=False)
    assert f.rgb is None and f.esdf is None and f.classes is None
    assert f.jpeg is not None and f.jpeg[:2] == b"\xff\xd8"
    assert bench.frame(fid, image="none").rgb is None
    small = bench.frame(fid, image_size=(60, 80))
    assert small.rgb is not None and small.rgb.shape == (60, 80, 3)
    with pytest.raises(ValueError):
        bench.frame(fid, image="png")
    with pytest.raises(ValueError):
        bench.frame(fid, image_size=(0, 10))


def test_bench_pickles_as_its_path(shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    again = pickle.loads(pickle.dumps(bench))
    assert again.frame_ids == bench.frame_ids and again.path == bench.path
    fid = bench.frame_ids[0]
    assert np.array_equal(again[fid].esdf, bench[fid].esdf)


def test_verify(shard_dir: Path) -> None:
    vega_bench.open(shard_dir).verify()
