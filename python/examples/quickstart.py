"""Quickstart: open a bench, plot one frame, score the straight-line baseline and print the paper's table.

    vega generate --source synthetic --frames 20 --seed 0 --out out/
    python python/examples/quickstart.py out/ frame.png
"""

import sys

import vega_bench
import vega_bench.plot


def main() -> None:
    path = sys.argv[1] if len(sys.argv) > 1 else "out/"
    png = sys.argv[2] if len(sys.argv) > 2 else "frame.png"

    bench = vega_bench.open(path)
    print(bench)
    frame = bench[bench.frame_ids[0]]
    print(frame)
    print(f"  rgb {frame.rgb.shape} {frame.rgb.dtype}, esdf {frame.esdf.shape} {frame.esdf.dtype} "
          f"(x-major, origin {frame.origin}, {frame.resolution} m), camera {frame.camera_height:.2f} m high")
    for goal in frame.goals[:4]:
        t = goal.trajectory
        print(f"  goal {goal.index:2d} {goal.kind:<10} {goal.label or '':<8} at ({goal.waypoint[0]:5.2f}, "
              f"{goal.waypoint[1]:5.2f}) m, {'/'.join(goal.modalities):<11} path {t.path.shape}, "
              f"reached={t.reached}, clearance {t.min_clearance:.2f} m")

    fig = vega_bench.plot.frame(frame)
    fig.savefig(png, dpi=100)
    print(f"wrote {png}")

    print("\nstraight-line baseline (1 m/s toward the goal):")
    report = vega_bench.evaluate(bench, bench.baseline("straight"))
    print(vega_bench.format_table(report), end="")
    print("\nMPPI reference trajectories:")
    print(vega_bench.format_table(vega_bench.evaluate(bench, bench.baseline("reference"))), end="")


if __name__ == "__main__":
    main()
