"""`vega_bench.evaluate` gives exactly what `vega eval --json` prints, for baselines computed in Python and
for a JSON Lines predictions file; the table matches `vega eval`'s text output character for character."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Dict, List, Tuple

import numpy as np
import pytest

import vega_bench
from conftest import run_vega


def straight_python(goal: Tuple[float, float], speed: float = 1.0, dt: float = 0.01, horizon: float = 5.0) -> np.ndarray:
    """The straight-line baseline written out in plain Python (the definition, not a call into Rust)."""
    gx, gy = float(goal[0]), float(goal[1])
    dist = math.sqrt(gx * gx + gy * gy)
    steps = int(math.floor(horizon / dt + 0.5))
    pts = []
    for k in range(steps + 1):
        s = min(speed * k * dt, dist)
        pts.append((gx, gy) if s >= dist else (gx / dist * s, gy / dist * s))
    return np.array(pts, dtype=np.float64)


def cli_eval(vega_bin: Path, shard_dir: Path, *args: str) -> Dict[str, Any]:
    return json.loads(run_vega(vega_bin, "eval", "--bench", str(shard_dir), *args, "--json"))


def test_straight_baseline_in_python_equals_cli(vega_bin: Path, shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    preds = {}
    for f in bench:
        for g in f.goals:
            for m in g.modalities:
                preds[(f.frame_id, g.index, m)] = straight_python(g.waypoint)
    ours = vega_bench.evaluate(bench, preds)
    theirs = cli_eval(vega_bin, shard_dir, "--baseline", "straight")
    assert ours == theirs
    assert ours["n_scored"] == len(preds) > 0 and ours["n_missing"] == 0 and not ours["errors"]
    # The Rust baseline and the Rust straight line agree with the Python definition bit for bit.
    for fid, gi, m, pts in bench.baseline("straight"):
        assert np.array_equal(pts, preds[(fid, gi, m)])
    g = bench[bench.frame_ids[0]].goals[0]
    assert np.array_equal(vega_bench.straight_line(g.waypoint), straight_python(g.waypoint))
    assert vega_bench.evaluate(bench, bench.baseline("straight")) == theirs


def test_reference_paths_from_frames_equal_cli(vega_bin: Path, shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    preds = [(f.frame_id, g.index, m, g.trajectory.path) for f in bench for g in f.goals for m in g.modalities]
    ours = vega_bench.evaluate(bench, preds)
    assert ours == cli_eval(vega_bin, shard_dir, "--baseline", "reference")
    assert ours == vega_bench.evaluate(bench, bench.baseline("reference"))


def perturbed_predictions(bench: vega_bench.Bench) -> List[Tuple[int, int, str, np.ndarray]]:
    """Reference paths bent by a deterministic wiggle (full-precision floats), some modalities left out,
    one unknown goal and one unknown frame (reported as errors, not fatal)."""
    rng = np.random.default_rng(123)
    out = []
    for f in bench:
        for g in f.goals:
            for m in g.modalities:
                if (g.index + len(m)) % 4 == 0:
                    continue  # leave some (goal, modality) pairs without a prediction
                p = g.trajectory.path.astype(np.float64)
                p = p + rng.normal(0.0, 0.15, size=p.shape) * np.linspace(0.0, 1.0, len(p))[:, None]
                out.append((f.frame_id, g.index, m, p))
    fid = bench.frame_ids[0]
    out.append((fid, 10_000, "wp", np.zeros((3, 2))))
    out.append((10**9, 0, "wp", np.zeros((3, 2))))
    return out


def test_jsonl_predictions_equal_cli(vega_bin: Path, shard_dir: Path, tmp_path: Path) -> None:
    bench = vega_bench.open(shard_dir)
    preds = perturbed_predictions(bench)
    path = tmp_path / "preds.jsonl"
    vega_bench.write_predictions(path, preds)
    theirs = cli_eval(vega_bin, shard_dir, "--predictions", str(path))
    # The same file through the CLI's parser, and the in-memory arrays the file was written from.
    assert vega_bench.evaluate(bench, path) == theirs
    assert vega_bench.evaluate(bench, preds) == theirs
    codes = sorted(e["code"] for e in theirs["errors"])
    assert codes == ["unknown_frame", "unknown_goal"]
    assert theirs["n_missing"] > 0 and theirs["n_scored"] == len(preds) - 2
    # Reading the file back gives the arrays that were written, bit for bit.
    back = vega_bench.read_predictions(path)
    assert [(a, b, c) for a, b, c, _ in back] == [(a, b, c) for a, b, c, _ in preds]
    assert all(np.array_equal(x[3], y[3]) for x, y in zip(back, preds))


def test_table_equals_cli_text(vega_bin: Path, shard_dir: Path, tmp_path: Path) -> None:
    bench = vega_bench.open(shard_dir)
    preds = perturbed_predictions(bench)
    path = tmp_path / "preds.jsonl"
    vega_bench.write_predictions(path, preds)
    text = run_vega(vega_bin, "eval", "--bench", str(shard_dir), "--predictions", str(path))
    assert vega_bench.format_table(vega_bench.evaluate(bench, path)) == text
    text = run_vega(vega_bin, "eval", "--bench", str(shard_dir), "--baseline", "straight")
    assert vega_bench.format_table(vega_bench.evaluate(bench, bench.baseline("straight"))) == text


def test_input_forms_agree(shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    preds = bench.baseline("straight")
    as_list = vega_bench.evaluate(bench, preds)
    as_dict = vega_bench.evaluate(bench, {(f, g, m): p for f, g, m, p in preds})
    assert as_list == as_dict
    # float32 points are widened exactly; a path string opens the bench.
    assert vega_bench.evaluate(str(shard_dir), preds) == as_list
    # Three-field tuples and two-field keys mean the waypoint modality.
    wp = [(f, g, p) for f, g, m, p in preds if m == "wp"]
    r = vega_bench.evaluate(bench, wp)
    assert list(r["per_modality"]) == ["wp"] and r["per_modality"]["wp"] == as_list["per_modality"]["wp"]
    assert vega_bench.evaluate(bench, {(f, g): p for f, g, p in wp}) == r


def test_scores_respond_to_the_trajectory(shard_dir: Path) -> None:
    """Standing still makes no progress and reaches nothing; the straight line makes progress."""
    bench = vega_bench.open(shard_dir)
    still = [(f, g, m, np.zeros((10, 2))) for f, g, m, _ in bench.baseline("straight")]
    r = vega_bench.evaluate(bench, still)
    assert r["overall"]["progress"] == 0.0
    far_goals = [p for p in bench.baseline("straight") if math.hypot(*p[3][-1]) > 0.5]
    assert vega_bench.evaluate(bench, [(f, g, m, np.zeros((10, 2))) for f, g, m, _ in far_goals])["overall"]["reached_rate"] == 0.0
    s = vega_bench.evaluate(bench, bench.baseline("straight"))
    assert s["overall"]["progress"] > 0.5


def test_dataframe(shard_dir: Path) -> None:
    pd = pytest.importorskip("pandas")
    bench = vega_bench.open(shard_dir)
    r = vega_bench.evaluate(bench, bench.baseline("reference"))
    df = vega_bench.evaluate(bench, bench.baseline("reference"), as_dataframe=True)
    assert isinstance(df, pd.DataFrame)
    assert list(df.index) == list(r["per_modality"]) + ["overall"]
    assert df.loc["overall", "progress"] == r["overall"]["progress"]
    assert df.loc["overall", "n"] == r["overall"]["n"]
    assert vega_bench.to_dataframe(r).equals(df)
