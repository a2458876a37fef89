#!/usr/bin/env python3
"""`vega bench geometry` against numpy / scipy versions of the same two stages, in one run.

- Plane fit, 640 x 480: a vectorised numpy RANSAC of the same shape as vega's (hypotheses from seeded point
  triples, scored on a 4096-point subsample, then a least-squares refit over all inliers of the best one by
  the eigenvector of their covariance) on a synthetic floor + clutter point map with 2 % outliers.
- Signed ESDF, 200 x 200: scipy.ndimage's exact EDT twice (distance to the nearest obstacle cell from the
  free cells, distance to the nearest free cell from the others), as the paper defines the two sides, on
  a class grid shaped like a frame's (a visible fan of free cells, obstacles, unknown elsewhere).

Both baselines run in this process, interleaved with `vega bench geometry --json` runs (same machine, same
minute); medians over the runs and the ratios are printed. Timings hold only on a quiet machine.

Usage:
  python3 bench/geometry_compare.py [--vega target/release/vega] [--runs 5] [--json OUT.json]
"""
import argparse
import json
import statistics
import subprocess
import sys
import time

import numpy as np

W, H = 640, 480


def point_map(seed):
    """A pinhole camera (fx = fy = 525) 1.2 m over a floor, pitched 12 deg down, boxes ahead, 2 % outliers."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    rays = np.stack([(u - W / 2) / 525.0, (v - H / 2) / 525.0, np.ones_like(u)], -1).reshape(-1, 3)
    p = np.radians(12.0)
    # camera axes in a world frame with z up: forward tilted down by p
    r = np.array([[1, 0, 0], [0, np.cos(p), np.sin(p)], [0, -np.sin(p), np.cos(p)]], np.float32)
    d = rays @ r.T  # camera-frame rays, y down
    h = 1.2
    t = np.where(d[:, 1] > 1e-3, h / np.maximum(d[:, 1], 1e-3), np.inf)
    t = np.minimum(t, 8.0)  # a wall at 8 m range where the floor is out of reach
    pts = rays * (t * np.linalg.norm(d, axis=1) / np.linalg.norm(rays, axis=1))[:, None]
    box = (np.abs(rays[:, 0] - 0.1) < 0.15) & (rays[:, 1] > -0.1)
    pts[box] *= 0.6
    pts += rng.normal(0, 0.005, pts.shape).astype(np.float32)
    out = rng.random(len(pts)) < 0.02
    pts[out] = rng.uniform(-3, 3, (out.sum(), 3)).astype(np.float32)
    return pts.astype(np.float32)


def numpy_plane_fit(pts, seed, hypotheses=100, subsample=4096, thresh=0.02):
    rng = np.random.default_rng(seed)
    sub = pts[rng.integers(0, len(pts), subsample)]
    tri = pts[rng.integers(0, len(pts), (hypotheses, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    dist = n @ sub.T - np.einsum("ij,ij->i", n, tri[:, 0])[:, None]
    best = int(np.argmax((np.abs(dist) < thresh).sum(1)))
    nb, db = n[best], float(n[best] @ tri[best, 0])
    inl = pts[np.abs(pts @ nb - db) < thresh]
    c = inl.mean(0)
    cov = (inl - c).T @ (inl - c)
    w, v = np.linalg.eigh(cov)
    return v[:, 0], c


def class_grid(seed, n=200):
    """0 free, 1 occupied, 2 unknown: a 90 deg fan of observed cells from the robot, 12 box obstacles."""
    rng = np.random.default_rng(seed)
    ix, iy = np.meshgrid(np.arange(n), np.arange(n) - n / 2, indexing="ij")
    fan = (np.abs(np.arctan2(iy, ix + 0.5)) < np.pi / 4) & (np.hypot(ix, iy) < 0.9 * n)
    g = np.where(fan, 0, 2).astype(np.uint8)
    for _ in range(12):
        x, y = rng.integers(10, n - 20), rng.integers(0, n - 20)
        g[x:x + rng.integers(3, 15), y:y + rng.integers(3, 15)] = 1
    return g


def scipy_esdf(g, res=0.05):
    from scipy import ndimage
    pos = ndimage.distance_transform_edt(g != 1) * res  # free: distance to the nearest obstacle
    neg = ndimage.distance_transform_edt(g != 0) * res  # occupied / unknown: distance to the nearest free cell
    return np.where(g == 0, pos, -neg)


def timed(f, reps):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append((time.perf_counter() - t) * 1e3)
    return ts


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vega", default="target/release/vega")
    ap.add_argument("--runs", type=int, default=5, help="interleaved runs of each side")
    ap.add_argument("--json", help="write the numbers here too")
    a = ap.parse_args()
    maps = [point_map(s) for s in range(5)]
    grids = [class_grid(s) for s in range(5)]
    vega, plane_np, esdf_sp = [], [], []
    for run in range(a.runs):
        out = subprocess.run([a.vega, "bench", "geometry", "--json"], check=True, capture_output=True, text=True)
        vega.append(json.loads(out.stdout.strip().splitlines()[-1]))
        for s, m in enumerate(maps):
            plane_np += timed(lambda: numpy_plane_fit(m, 100 * run + s), 4)
        for g in grids:
            esdf_sp += timed(lambda: scipy_esdf(g), 20)
    med = statistics.median
    v_plane = med(r["plane_fit_ms"] for r in vega)
    v_bev = med(r["level_bev_visibility_ms"] for r in vega)
    v_esdf = med(r["esdf_ms"] for r in vega)
    res = {
        "runs": a.runs,
        "threads": vega[0].get("threads"),
        "vega_plane_fit_ms": v_plane,
        "vega_level_bev_visibility_ms": v_bev,
        "vega_esdf_ms": v_esdf,
        "numpy_plane_fit_ms": med(plane_np),
        "scipy_two_edt_esdf_ms": med(esdf_sp),
        "plane_fit_ratio": med(plane_np) / v_plane,
        "esdf_ratio": med(esdf_sp) / v_esdf,
    }
    print(f"geometry, medians over {a.runs} interleaved runs (vega: {res['threads']} threads)")
    print(f"  plane fit 640x480     vega {v_plane:7.3f} ms   numpy RANSAC + refit {res['numpy_plane_fit_ms']:7.3f} ms"
          f"   {res['plane_fit_ratio']:5.1f}x")
    print(f"  signed ESDF 200x200   vega {v_esdf:7.3f} ms   scipy two EDTs       {res['scipy_two_edt_esdf_ms']:7.3f} ms"
          f"   {res['esdf_ratio']:5.1f}x")
    print(f"  levelling + BEV + visibility: vega {v_bev:.3f} ms (no baseline)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())
