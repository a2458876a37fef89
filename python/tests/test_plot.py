"""`vega_bench.plot.frame`: a three-panel figure like `vega render`, saved as a PNG."""

from __future__ import annotations

from pathlib import Path

import pytest

import vega_bench
from conftest import skip_or_fail


def test_frame_figure(shard_dir: Path, tmp_path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import vega_bench.plot
    except ImportError as e:
        skip_or_fail(f"matplotlib is not installed ({e})")
    bench = vega_bench.open(shard_dir)
    f = bench[bench.frame_ids[0]]
    fig = vega_bench.plot.frame(f)
    axes = fig.axes
    assert len(axes) >= 3  # RGB, BEV, ESDF (+ colour bar)
    rgb_ax, bev_ax, esdf_ax = axes[:3]
    # BEV panels in metres, x forward up, y left to the left.
    x0, x1, y0, y1 = f.extent
    assert esdf_ax.get_ylim() == pytest.approx((x0, x1))
    assert esdf_ax.get_xlim() == pytest.approx((y1, y0))
    # One trajectory line per goal, one marker per goal (plus the robot).
    assert len(esdf_ax.get_lines()) >= 2 * len(f.goals)
    n_boxes = sum(1 for g in f.goals if g.box is not None)
    assert len(rgb_ax.patches) == n_boxes
    out = tmp_path / "frame.png"
    fig.savefig(out, dpi=60)
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError):
        vega_bench.plot.frame(bench.frame(f.frame_id, grids=False))
