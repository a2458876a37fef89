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

It also scores both against the issue's criterion, "best cost <= the numpy reference's on at least 6 of 8
goals" (`results/mppi_reference_quality.json`, one draw per goal at seed = goal index): per goal the
fraction of seeds whose cost is <= the reference's, and from those fractions the probability that a run
with fresh seeds meets the criterion (Poisson-binomial, the goals being independent). Run on numpy itself,
this is how often the reference would meet its own criterion on a rerun. Per goal, a two-sided Mann-Whitney
U test (scipy, when installed) says whether vega's and numpy's cost distributions differ.

    python3 bench/mppi_quality.py --vega target/release/vega --seeds 24 [--seed-base 100] [--json]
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


def p_at_least(ps, k):
    """P(at least k successes) for independent trials with success probabilities ps (Poisson-binomial)."""
    dist = [1.0]
    for p in ps:
        nxt = [0.0] * (len(dist) + 1)
        for i, q in enumerate(dist):
            nxt[i] += q * (1 - p)
            nxt[i + 1] += q * p
        dist = nxt
    return sum(dist[k:])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vega", default="target/release/vega")
    ap.add_argument("--seeds", type=int, default=9)
    ap.add_argument("--seed-base", type=int, default=100,
                    help="seeds run are seed-base .. seed-base + seeds - 1 (the default keeps clear of the "
                         "reference's own seeds 0..7)")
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
    with open(os.path.join(ref, "results", "mppi_reference_quality.json")) as f:
        reference = [r["cost"] for r in json.load(f)["implementations"]["mppi_numpy[loop]"]]
    try:
        from scipy.stats import mannwhitneyu
    except ImportError:  # report without the test
        mannwhitneyu = None

    rows = []
    for gi, g in enumerate(goals):
        ours, theirs = [], []
        for seed in range(args.seed_base, args.seed_base + args.seeds):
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
        r_cost = reference[gi]
        p_u = (float(mannwhitneyu([c for c, _ in ours], [c for c, _ in theirs], alternative="two-sided").pvalue)
               if mannwhitneyu is not None else None)
        rows.append({
            "goal": gi, "xy": g,
            "vega_median": mo, "vega_min": min(c for c, _ in ours), "vega_max": max(c for c, _ in ours),
            "numpy_median": mt, "numpy_min": min(c for c, _ in theirs), "numpy_max": max(c for c, _ in theirs),
            "vega_median_le_numpy": mo <= mt,
            "reference_cost": r_cost,
            "vega_p_le_reference": sum(c <= r_cost for c, _ in ours) / len(ours),
            "numpy_p_le_reference": sum(c <= r_cost for c, _ in theirs) / len(theirs),
            "mann_whitney_p": p_u,
            "vega_collisions": sum(x for _, x in ours), "numpy_collisions": sum(x for _, x in theirs),
        })
    summary = {
        "bench": "mppi_quality", "seeds": args.seeds, "seed_base": args.seed_base,
        "criterion": "best cost <= the numpy reference's on >= 6 of 8 goals",
        "vega_p_criterion": p_at_least([r["vega_p_le_reference"] for r in rows], 6),
        "numpy_p_criterion": p_at_least([r["numpy_p_le_reference"] for r in rows], 6),
        "vega_expected_goals_le_reference": sum(r["vega_p_le_reference"] for r in rows),
        "numpy_expected_goals_le_reference": sum(r["numpy_p_le_reference"] for r in rows),
        "goals_vega_median_le_numpy": sum(r["vega_median_le_numpy"] for r in rows),
        "goals_within_5pct": sum(r["vega_median"] <= 1.05 * r["numpy_median"] for r in rows),
        "vega_collisions": sum(r["vega_collisions"] for r in rows),
        "numpy_collisions": sum(r["numpy_collisions"] for r in rows),
        "goals": rows,
    }
    if args.json:
        print(json.dumps(summary))
        return
    print(f"{'goal':>4} {'vega median [min, max]':>28} {'numpy median [min, max]':>28}  <=  coll v/n"
          f" {'ref':>8} P(<=ref) v/n  M-W p")
    for r in rows:
        mw = f"{r['mann_whitney_p']:.2f}" if r["mann_whitney_p"] is not None else "-"
        print(f"{r['goal']:>4} {r['vega_median']:>9.2f} [{r['vega_min']:7.2f}, {r['vega_max']:7.2f}] "
              f"{r['numpy_median']:>9.2f} [{r['numpy_min']:7.2f}, {r['numpy_max']:7.2f}]  "
              f"{'yes' if r['vega_median_le_numpy'] else 'no ':>3}  {r['vega_collisions']}/{r['numpy_collisions']}"
              f"  {r['reference_cost']:>8.2f} {r['vega_p_le_reference']:.2f}/{r['numpy_p_le_reference']:.2f}  {mw:>5}")
    print(f"vega median <= numpy median on {summary['goals_vega_median_le_numpy']} of {len(rows)} goals "
          f"(within 5 %: {summary['goals_within_5pct']}); collisions vega {summary['vega_collisions']}, "
          f"numpy {summary['numpy_collisions']} over {args.seeds} seeds per goal")
    print(f"goals <= the reference's cost, expected per run: vega {summary['vega_expected_goals_le_reference']:.2f}, "
          f"numpy {summary['numpy_expected_goals_le_reference']:.2f}; P(>= 6 of 8): vega "
          f"{summary['vega_p_criterion']:.3f}, numpy itself {summary['numpy_p_criterion']:.3f}")


if __name__ == "__main__":
    main()
