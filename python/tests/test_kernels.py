"""The ESDF and MPPI kernels called from Python: known distances, the shard's own ESDF and plans
reproduced, determinism, argument errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import vega_bench


def test_esdf_distances_on_a_small_grid() -> None:
    classes = np.zeros((7, 5), dtype=np.uint8)
    classes[3, 2] = 1  # one occupied cell
    e = vega_bench.esdf(classes, resolution=0.5, origin=(0.0, 0.0))
    assert e.shape == (7, 5) and e.dtype == np.float32
    ix, iy = np.meshgrid(np.arange(7), np.arange(5), indexing="ij")
    expected = 0.5 * np.hypot(ix - 3, iy - 2)
    free = classes == 0
    assert np.allclose(e[free], expected[free], atol=1e-6)
    assert e[3, 2] == pytest.approx(-0.5)  # the nearest free cell is one cell away
    # Unknown cells: negative; with the paper's policy free cells ignore them, with unknown_is_obstacle not.
    classes[0, :] = 2
    paper = vega_bench.esdf(classes, 0.5, (0.0, 0.0))
    strict = vega_bench.esdf(classes, 0.5, (0.0, 0.0), policy="unknown_is_obstacle")
    assert (paper[0] < 0).all() and paper[1, 0] == pytest.approx(0.5 * np.hypot(2, 2))
    assert strict[1, 0] == pytest.approx(0.5)
    # Any integer dtype and strides work; the result is in the same (ix, iy) order.
    assert np.array_equal(vega_bench.esdf(classes.astype(np.int64), 0.5, (0.0, 0.0)), paper)
    assert np.array_equal(vega_bench.esdf(np.asfortranarray(classes), 0.5, (0.0, 0.0)), paper)


def test_esdf_argument_errors() -> None:
    with pytest.raises(ValueError, match="0 \\(free\\)"):
        vega_bench.esdf(np.full((4, 4), 3, dtype=np.uint8))
    with pytest.raises(ValueError):
        vega_bench.esdf(np.zeros(4, dtype=np.uint8))
    with pytest.raises(ValueError):
        vega_bench.esdf(np.zeros((4, 4), dtype=np.uint8), resolution=0.0)
    with pytest.raises(ValueError, match="policy"):
        vega_bench.esdf(np.zeros((4, 4), dtype=np.uint8), policy="nvblox")
    with pytest.raises(ValueError):
        vega_bench.esdf(np.zeros((4, 4), dtype=np.float32))


def test_esdf_of_shard_classes_is_the_shard_esdf(shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    for f in bench:
        assert np.array_equal(vega_bench.esdf(f.classes, f.resolution, f.origin), f.esdf)


def test_plan_reaches_an_open_goal_and_is_deterministic() -> None:
    classes = np.zeros((200, 200), dtype=np.uint8)
    e = vega_bench.esdf(classes, 0.05, (0.0, -5.0))
    a = vega_bench.plan(e, (3.0, 1.0), seed=1, samples=1024, iterations=3)
    b = vega_bench.plan(e, (3.0, 1.0), seed=1, samples=1024, iterations=3)
    assert a.reached and a.collision_free and a.closest_dist <= 0.5
    assert a.path.shape == (501, 2) and a.poses.shape == (101, 3) and a.controls.shape == (100, 2)
    assert np.array_equal(a.path, b.path) and a.cost == b.cost
    c = vega_bench.plan(e, (3.0, 1.0), seed=2, samples=1024, iterations=3)
    assert not np.array_equal(a.controls, c.controls)
    # A wall across the way: the plan stays collision-free or says it is not.
    classes[60:64, :] = 1
    w = vega_bench.plan(vega_bench.esdf(classes), (5.0, 0.0), samples=1024, iterations=3)
    assert not (w.reached and w.collision_free)


def test_plan_reproduces_shard_trajectories(shard_dir: Path) -> None:
    from conftest import SEED

    bench = vega_bench.open(shard_dir)
    f = bench[bench.frame_ids[0]]
    for g in f.goals[:3]:
        t = vega_bench.plan(f.esdf, g.waypoint, f.resolution, f.origin, seed=SEED, frame_id=f.frame_id,
                            goal_index=g.index)
        assert np.array_equal(t.path, g.trajectory.path), f"goal {g.index}"
        assert t.cost == g.trajectory.cost and t.reached == g.trajectory.reached


def test_plan_argument_errors() -> None:
    e = np.ones((20, 20), dtype=np.float32)
    with pytest.raises(ValueError, match="unknown MPPI parameter"):
        vega_bench.plan(e, (1.0, 0.0), sample_count=10)
    with pytest.raises(ValueError, match="samples"):
        vega_bench.plan(e, (1.0, 0.0), samples=0)
    with pytest.raises(ValueError, match="not finite"):
        vega_bench.plan(np.full((20, 20), np.nan, dtype=np.float32), (1.0, 0.0))
    with pytest.raises(ValueError):
        vega_bench.plan(e, (float("nan"), 0.0))
    d = vega_bench.mppi_defaults()
    assert d["samples"] == 8192 and d["horizon_steps"] == 100 and d["dt"] == 0.05 and d["lambda"] == 1.0
