#!/usr/bin/env python3
"""MPPI quality against the reference, as distributions over seeds.

MPPI is stochastic, and vega's noise (a counter-based generator) is not numpy's: a single seed's best cost
is one draw from a distribution, and two exact implementations of the same algorithm beat each other on a
goal about half of the time (the reference's own PyTorch port is <= numpy on 3 of its 8 goals at the
reference's seeds). So this script compares like with like: for every reference goal it runs the numpy
reference (`mppi_numpy.mppi`, cumsum variant, `default_rng(seed)`) and `vega plan --seed` over the same
number of seeds, re-evaluates both in float64 with the reference's `evaluate_traj_np` convention (vega's
`cost` is that re-evaluation), and prints per goal the median, min and max of both, whether vega's median
is <= numpy's, and the collision count of each. Exit status 0 always: this is a report, not a test.

    python3 bench/mppi_quality.py --vega target/release/vega --seeds 9 [--json]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile


def find_reference():
    here = os.path.dirname(os.path.abspath(__file__))
    cand = os.environ.get("VEGA_SHARED") or os.path.join(here, "..", "..", "shared")
    ref = os.path.join(cand, "reference", "mppi")
    if not os.path.isdir(ref):
        sys.exit(f"reference MPPI not found at {ref} (set VEGA_SHARED to the shared/ folder)")
    return ref


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vega", default="target/release/vega")
    ap.add_argument("--seeds", type=int, default=9)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    ref = find_reference()
    sys.path.insert(0, ref)
    os.environ.setdefault("MPPI_REF_OUT", tempfile.mkdtemp(prefix="mppi_quality_"))
    import numpy as np  # noqa: E402

    import common  # noqa: E402  (the reference's conventions)
    import mppi_numpy  # noqa: E402

    esdf, meta = common.make_data()
    s = meta["mppi"]
    goals = [g["xy"] for g in meta["goals"]]
    esdf_path = os.path.join(ref, "data", "esdf_200.npy")

    rows = []
    for gi, g in enumerate(goals):
        ours, theirs = [], []
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            _, ub, _ = mppi_numpy.mppi(esdf, g, common.nominal_controls(g, s), rng, s, "cumsum")
            ev = common.evaluate_traj_np(esdf, ub, g, s)
            theirs.append((float(ev["cost"]), bool(ev["collides"])))
            out = subprocess.run(
                [args.vega, "plan", "--esdf", esdf_path, "--goal", f"{g[0]},{g[1]}", "--seed", str(seed), "--json"],
                check=True, capture_output=True, text=True,
            ).stdout
            p = json.loads(out)
            ours.append((float(p["cost"]), not bool(p["collision_free"])))
        mo = statistics.median(c for c, _ in ours)
        mt = statistics.median(c for c, _ in theirs)
        rows.append({
            "goal": gi, "xy": g,
            "vega_median": mo, "vega_min": min(c for c, _ in ours), "vega_max": max(c for c, _ in ours),
            "numpy_median": mt, "numpy_min": min(c for c, _ in theirs), "numpy_max": max(c for c, _ in theirs),
            "vega_median_le_numpy": mo <= mt,
            "vega_collisions": sum(x for _, x in ours), "numpy_collisions": sum(x for _, x in theirs),
        })
    summary = {
        "bench": "mppi_quality", "seeds": args.seeds,
        "goals_vega_median_le_numpy": sum(r["vega_median_le_numpy"] for r in rows),
        "goals_within_5pct": sum(r["vega_median"] <= 1.05 * r["numpy_median"] for r in rows),
        "vega_collisions": sum(r["vega_collisions"] for r in rows),
        "numpy_collisions": sum(r["numpy_collisions"] for r in rows),
        "goals": rows,
    }
    if args.json:
        print(json.dumps(summary))
        return
    print(f"{'goal':>4} {'vega median [min, max]':>28} {'numpy median [min, max]':>28}  <=  coll v/n")
    for r in rows:
        print(f"{r['goal']:>4} {r['vega_median']:>9.2f} [{r['vega_min']:7.2f}, {r['vega_max']:7.2f}] "
              f"{r['numpy_median']:>9.2f} [{r['numpy_min']:7.2f}, {r['numpy_max']:7.2f}]  "
              f"{'yes' if r['vega_median_le_numpy'] else 'no ':>3}  {r['vega_collisions']}/{r['numpy_collisions']}")
    print(f"vega median <= numpy median on {summary['goals_vega_median_le_numpy']} of {len(rows)} goals "
          f"(within 5 %: {summary['goals_within_5pct']}); collisions vega {summary['vega_collisions']}, "
          f"numpy {summary['numpy_collisions']} over {args.seeds} seeds per goal")


if __name__ == "__main__":
    main()
