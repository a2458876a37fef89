"""Matplotlib figures of VEGA-Bench frames, laid out like ``vega render`` (the paper's Fig. 3).

>>> import vega_bench, vega_bench.plot
>>> fig = vega_bench.plot.frame(vega_bench.open("out/")[0])
>>> fig.savefig("frame.png", dpi=120)

Left: the RGB frame with the object goals' boxes and labels. Middle: the BEV map (observed free space
white, occupied and unobserved black). Right: the signed ESDF as a colour map (turbo for clearance >= 0,
the darkest blues for negative values, a black zero contour) with every goal (marker + index) and its MPPI
trajectory in the goal's colour (dashed when it collides, hollow marker when the goal is not reached). The
BEV panels show the robot frame as a driver sees it: x (forward) up, y (left) to the left, in metres.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Tuple

import numpy as np

from . import Frame, Trajectory

__all__ = ["frame", "bev", "esdf", "rgb", "goal_colour", "ESDF_VMIN_CAP", "ESDF_VMAX_CAP"]

#: ESDF values are mapped over [max(min, -ESDF_VMIN_CAP), min(max, ESDF_VMAX_CAP)] metres (as vega render).
ESDF_VMIN_CAP = 2.0
ESDF_VMAX_CAP = 4.0
#: Fraction of the colour map used for negative ESDF values (the dark-blue end of turbo).
_NEGATIVE_SHARE = 0.2


def _pyplot() -> Any:
    try:
        import matplotlib

        if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline") and \
                not _has_display():
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("vega_bench.plot needs matplotlib: pip install matplotlib") from e
    return plt


def _has_display() -> bool:
    import os
    import sys

    return sys.platform in ("win32", "darwin") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def goal_colour(index: int) -> Tuple[float, float, float, float]:
    """The colour of goal ``index`` (matplotlib's tab20, the same goal keeps its colour in every panel)."""
    import matplotlib

    return matplotlib.colormaps["tab20"](index % 20)


def _bev_extent(f: Frame) -> Tuple[float, float, float, float]:
    """imshow extent (left, right, bottom, top) for an array displayed x up, y to the left."""
    x0, x1, y0, y1 = f.extent
    return (y1, y0, x0, x1)


def _to_display(grid: np.ndarray) -> np.ndarray:
    """An x-major (ix, iy) grid as an image: rows from x max (top) down, columns from y max (left)."""
    return np.asarray(grid)[::-1, ::-1]


def rgb(f: Frame, ax: Any) -> None:
    """Draws the RGB frame with the object goals' boxes and labels into ``ax``."""
    if f.rgb is None:
        raise ValueError("the frame was read without its image (image='none')")
    ax.imshow(f.rgb)
    sy = f.rgb.shape[0] / f.height
    sx = f.rgb.shape[1] / f.width
    from matplotlib.patches import Rectangle

    for g in f.goals:
        if g.box is None:
            continue
        x1, y1, x2, y2 = g.box
        c = goal_colour(g.index)
        ax.add_patch(Rectangle((x1 * sx, y1 * sy), (x2 - x1) * sx, (y2 - y1) * sy, fill=False, edgecolor=c, lw=2))
        ax.text(x1 * sx, y1 * sy - 3, f"{g.index}: {g.label or ''}", color="white", fontsize=8, va="bottom",
                bbox=dict(facecolor=c, edgecolor="none", pad=1.5, alpha=0.9))
    ax.set_title(f"frame {f.frame_id}: RGB and object goals")
    ax.set_axis_off()


def bev(f: Frame, ax: Any) -> None:
    """Draws the BEV map (free white, occupied and unknown black) into ``ax``, axes in metres."""
    if f.classes is None:
        raise ValueError("the frame was read without its grids (grids=False)")
    free = (_to_display(f.classes) == 0).astype(np.float32)
    ax.imshow(free, cmap="gray", vmin=0.0, vmax=1.0, extent=_bev_extent(f), interpolation="nearest")
    ax.plot([0.0], [0.0], marker="^", color="tab:red", markersize=9)
    ax.set_title("BEV: free (white), occupied / unknown (black)")
    ax.set_xlabel("y (m, left +)")
    ax.set_ylabel("x (m, forward)")


def _esdf_cmap_norm(values: np.ndarray) -> Tuple[Any, "_ShiftedNorm"]:
    """Turbo with its dark-blue end kept for negative values, and the norm that puts zero at the split."""
    import matplotlib
    from matplotlib.colors import ListedColormap

    lo = min(max(float(values.min()), -ESDF_VMIN_CAP), -1e-3)
    hi = max(min(float(values.max()), ESDF_VMAX_CAP), 1e-3)
    turbo = matplotlib.colormaps["turbo"]
    n_neg = int(256 * _NEGATIVE_SHARE)
    cmap = ListedColormap(np.vstack([turbo(np.linspace(0.0, 0.08, n_neg)), turbo(np.linspace(0.1, 1.0, 256 - n_neg))]))
    return cmap, _ShiftedNorm(lo, hi, _NEGATIVE_SHARE)


class _ShiftedNorm:
    """Piecewise-linear normalisation: [vmin, 0] → [0, share], [0, vmax] → [share, 1]."""

    def __init__(self, vmin: float, vmax: float, share: float) -> None:
        self.vmin, self.vmax, self.share = vmin, vmax, share

    def __call__(self, value: Any, clip: Optional[bool] = None) -> Any:
        v = np.ma.asarray(value, dtype=np.float64)
        neg = self.share * (v - self.vmin) / (0.0 - self.vmin)
        pos = self.share + (1.0 - self.share) * v / self.vmax
        out = np.ma.where(v < 0.0, neg, pos)
        return np.ma.clip(out, 0.0, 1.0)

    def inverse(self, value: Any) -> Any:
        u = np.asarray(value, dtype=np.float64)
        neg = self.vmin + (u / self.share) * (0.0 - self.vmin)
        pos = (u - self.share) / (1.0 - self.share) * self.vmax
        return np.where(u < self.share, neg, pos)


def _draw_trajectory(ax: Any, t: Trajectory, colour: Any) -> None:
    ax.plot(t.path[:, 1], t.path[:, 0], color=colour, lw=1.8, ls="-" if t.collision_free else "--")


def esdf(f: Frame, ax: Any, trajectories: Optional[Sequence[Trajectory]] = None, colorbar: bool = True) -> Any:
    """Draws the signed ESDF with the goals and trajectories into ``ax`` (axes in metres); returns the image.

    ``trajectories`` replaces the frame's reference trajectories (e.g. a policy's), matched by
    ``goal_index``.
    """
    if f.esdf is None:
        raise ValueError("the frame was read without its grids (grids=False)")
    cmap, norm = _esdf_cmap_norm(f.esdf)
    disp = _to_display(f.esdf)
    from matplotlib.colors import Normalize

    # imshow needs a Normalize; map through the piecewise norm ourselves and show the result in [0, 1].
    im = ax.imshow(norm(disp), cmap=cmap, norm=Normalize(0.0, 1.0), extent=_bev_extent(f), interpolation="nearest")
    x0, x1, y0, y1 = f.extent
    nx, ny = f.grid_shape
    xs = x0 + (np.arange(nx) + 0.5) * f.resolution
    ys = y0 + (np.arange(ny) + 0.5) * f.resolution
    ax.contour(ys, xs, f.esdf, levels=[0.0], colors="black", linewidths=0.8)
    ax.set_xlim(y1, y0)
    ax.set_ylim(x0, x1)
    by_goal = {t.goal_index: t for t in (trajectories if trajectories is not None else f.trajectories)}
    for g in f.goals:
        c = goal_colour(g.index)
        t = by_goal.get(g.index)
        if t is not None:
            _draw_trajectory(ax, t, c)
        reached = t.reached if t is not None else True
        ax.plot([g.waypoint[1]], [g.waypoint[0]], marker="o", markersize=7, markeredgecolor=c, markeredgewidth=2,
                markerfacecolor=c if reached else "none")
        ax.annotate(str(g.index), (g.waypoint[1], g.waypoint[0]), textcoords="offset points", xytext=(4, 4),
                    fontsize=7, color="white")
    ax.plot([0.0], [0.0], marker="^", color="white", markeredgecolor="black", markersize=9)
    ax.set_title("signed ESDF, goals and MPPI trajectories")
    ax.set_xlabel("y (m, left +)")
    ax.set_ylabel("x (m, forward)")
    if colorbar:
        cb = ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        ticks = np.array(sorted({norm.vmin, 0.0, norm.vmax} | set(np.arange(np.ceil(norm.vmin), norm.vmax + 1e-9, 1.0))))
        cb.set_ticks(np.asarray(norm(ticks)))
        cb.set_ticklabels([f"{v:.1f}" for v in ticks])
        cb.set_label("ESDF (m)")
    return im


def frame(f: Frame, *, trajectories: Optional[Sequence[Trajectory]] = None, figsize: Tuple[float, float] = (18.0, 5.6),
          dpi: int = 100) -> Any:
    """A matplotlib Figure of one frame, like ``vega render``: RGB with boxes and labels, the BEV map, and
    the ESDF with goals and trajectories (``trajectories`` replaces the reference ones). The frame must have
    been read with its image and grids (the defaults)."""
    plt = _pyplot()
    kw = dict(figsize=figsize, dpi=dpi, gridspec_kw={"width_ratios": [1.33, 1.0, 1.15]})
    try:
        fig, axes = plt.subplots(1, 3, layout="constrained", **kw)
    except TypeError:  # matplotlib < 3.5
        fig, axes = plt.subplots(1, 3, **kw)
    rgb(f, axes[0])
    bev(f, axes[1])
    esdf(f, axes[2], trajectories=trajectories)
    fig.suptitle(f"VEGA-Bench frame {f.frame_id}: {len(f.goals)} goals "
                 f"(camera {f.camera_height:.2f} m, pitch {np.degrees(f.pitch):.1f}°)")
    return fig
