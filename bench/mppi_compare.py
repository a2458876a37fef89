#!/usr/bin/env python3
"""Side-by-side MPPI comparison on the reference map, in one run: the reference numpy and PyTorch (CPU)
implementations of shared/reference/mppi and `vega bench mppi --json`.

Same inputs for all: the 200 x 200 ESDF (0.05 m) and the 8 goals of shared/reference/mppi/data, the paper's
parameters (K = 8192, H = 100, 5 iterations). Quality runs use seed = goal index; timing runs use other
seeds. Prints a timing table (median seconds per goal, rollout-steps/s, ratio to vega) and a per-goal
quality table (float64 re-evaluated cost, reached, collision-free, min clearance).

Usage:
  python3 bench/mppi_compare.py [--vega target/release/vega] [--repeats 5] [--threads 2]
                                [--skip-numpy] [--skip-torch] [--json OUT.json]

The reference is found at $VEGA_SHARED/reference/mppi, else ../shared/reference/mppi relative to the repo
root. numpy is required for the numpy reference (pip install numpy scipy); torch is optional (skipped if
not installed). Timings hold only on a quiet machine; run nothing else beside it.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def find_reference():
    cands = []
    if os.environ.get("VEGA_SHARED"):
        cands.append(os.path.join(os.environ["VEGA_SHARED"], "reference", "mppi"))
    cands.append(os.path.join(REPO, "..", "shared", "reference", "mppi"))
    cands.append(os.path.join(REPO, "shared", "reference", "mppi"))
    for c in cands:
        if os.path.exists(os.path.join(c, "common.py")):
            return os.path.abspath(c)
    sys.exit("reference MPPI not found (set VEGA_SHARED or put shared/ beside the repo): tried " + ", ".join(cands))


def run_reference(module, name, repeats, make_gen, threads_note):
    """Quality (seed = goal index) and timing (seeds 1000 + 100 i + r) for one reference implementation."""
    import numpy as np
    common = sys.modules["common"]
    esdf, meta = common.make_data()
    s = meta["mppi"]
    goals = [g["xy"] for g in meta["goals"]]
    esdf_arg = module.Esdf(esdf) if hasattr(module, "Esdf") else esdf
    steps = s["num_samples"] * s["horizon_steps"] * s["iterations"]
    # warm-up
    module.mppi(esdf_arg, goals[0], common.nominal_controls(goals[0], s), make_gen(999), s, "loop")
    quality, times = [], []
    for gi, g in enumerate(goals):
        U0 = common.nominal_controls(g, s)
        _, Ub, _ = module.mppi(esdf_arg, g, U0, make_gen(gi), s, "loop")
        ev = common.evaluate_traj_np(esdf, np.asarray(Ub), g, s)
        quality.append({"goal": g, "cost": ev["cost"], "reached": ev["goal_reached"],
                        "collision_free": not ev["collides"], "min_clearance": ev["min_clearance"]})
        for r in range(repeats):
            gen = make_gen(1000 + 100 * gi + r)
            t0 = time.perf_counter()
            module.mppi(esdf_arg, g, U0, gen, s, "loop")
            times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return {"name": name, "threads": threads_note, "median_s": med, "rollout_steps_per_s": steps / med,
            "goals": quality}


def run_vega(path, repeats, threads):
    cmd = [path, "bench", "mppi", "--json", "--repeats", str(repeats)]
    if threads:
        cmd += ["--threads", str(threads)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    line = [l for l in out.splitlines() if l.strip().startswith("{")][-1]
    r = json.loads(line)
    return {"name": "vega (Rust)", "threads": r.get("threads", threads), "median_s": r["median_ms_per_goal"] / 1e3,
            "rollout_steps_per_s": r["rollout_steps_per_s"],
            "goals": [{"goal": g["goal"], "cost": g["cost"], "reached": g["reached"],
                       "collision_free": g["collision_free"], "min_clearance": g["min_clearance"]}
                      for g in r["goals"]]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vega", default=os.path.join(REPO, "target", "release", "vega"))
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per goal")
    ap.add_argument("--threads", type=int, default=2, help="threads for torch and vega")
    ap.add_argument("--skip-numpy", action="store_true")
    ap.add_argument("--skip-torch", action="store_true")
    ap.add_argument("--json", help="also write all results to this file")
    args = ap.parse_args()

    ref = find_reference()
    sys.path.insert(0, ref)
    os.environ.setdefault("MPPI_REF_OUT", tempfile.mkdtemp(prefix="mppi_ref_"))
    results = []

    if not args.skip_numpy:
        try:
            import numpy as np
            import common  # noqa: F401  (the reference's conventions module)
            import mppi_numpy
            results.append(run_reference(mppi_numpy, "numpy f32 (loop)", args.repeats,
                                         lambda seed: np.random.default_rng(seed), 1))
        except ImportError as e:
            print(f"numpy reference skipped: {e} (pip install numpy scipy)", file=sys.stderr)

    if not args.skip_torch:
        try:
            import torch
            import common  # noqa: F401
            import mppi_torch
            torch.set_num_threads(args.threads)
            results.append(run_reference(mppi_torch, "PyTorch CPU f32 (loop)", args.repeats,
                                         lambda seed: torch.Generator().manual_seed(seed), args.threads))
        except ImportError as e:
            print(f"PyTorch reference skipped: {e}", file=sys.stderr)

    if os.path.exists(args.vega):
        results.append(run_vega(args.vega, args.repeats, args.threads))
    else:
        print(f"vega binary not found at {args.vega} (cargo build --release)", file=sys.stderr)

    if not results:
        sys.exit("nothing ran")
    vega = next((r for r in results if r["name"].startswith("vega")), None)
    print()
    print(f"{'implementation':<24} {'threads':>7} {'ms/goal (median)':>17} {'rollout-steps/s':>16} {'vs vega':>8}")
    for r in results:
        ratio = f"{r['median_s'] / vega['median_s']:.1f}x" if vega else "-"
        print(f"{r['name']:<24} {str(r['threads']):>7} {r['median_s'] * 1e3:>17.2f} {r['rollout_steps_per_s']:>16.3e} {ratio:>8}")
    print()
    head = f"{'goal':<14}" + "".join(f" {r['name'][:22]:>34}" for r in results)
    print(head)
    print(f"{'':<14}" + "".join(f" {'cost  reached  coll-free  clear':>34}" for _ in results))
    for gi in range(len(results[0]["goals"])):
        row = f"{str(results[0]['goals'][gi]['goal']):<14}"
        for r in results:
            g = r["goals"][gi] if gi < len(r["goals"]) else None
            row += (f" {g['cost']:>10.3f} {str(g['reached']):>8} {str(g['collision_free']):>10} {g['min_clearance']:>6.3f}"
                    if g else f" {'-':>34}")
        print(row)
    print("\nMPPI is stochastic: the hard goals (1, 3, 4, 7) are bimodal across seeds; compare costs as "
          "distributions, not digit by digit.")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
