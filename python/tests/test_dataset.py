"""`vega_bench.torch.VegaDataset`: one item per (frame, goal, modality), correctly shaped tensors through a
2-worker DataLoader, no Rust handle pickled."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

import vega_bench
from conftest import skip_or_fail

try:
    import torch
    from torch.utils.data import DataLoader

    from vega_bench.torch import VegaDataset, collate
except ImportError as e:  # torch is optional outside CI
    torch = None  # type: ignore[assignment]
    _IMPORT_ERROR = e


@pytest.fixture(autouse=True)
def _need_torch() -> None:
    if torch is None:
        skip_or_fail(f"PyTorch is not installed ({_IMPORT_ERROR}); pip install torch")


def expected_items(bench: vega_bench.Bench, modalities=("text", "box", "wp")):
    return [(f.frame_id, g.index, m) for f in bench for g in f.goals for m in g.modalities if m in modalities]


def test_items_are_the_papers_tuples(shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    ds = VegaDataset(shard_dir)
    keys = expected_items(bench)
    assert len(ds) == len(keys) and [ds.item_key(i) for i in range(len(ds))] == keys
    assert ds.n_frames == len(bench)
    for i in range(len(ds)):
        item = ds[i]
        fid, gi, m = keys[i]
        f = bench[fid]
        g = f.goal(gi)
        assert item["image"].shape == (3, f.height, f.width) and item["image"].dtype == torch.uint8
        assert torch.equal(item["image"], torch.from_numpy(f.rgb).permute(2, 0, 1))
        assert item["modality"].item() == vega_bench.MODALITY_IDS[m] and item["modality_name"] == m
        assert item["trajectory"].shape == (501, 2) and item["trajectory"].dtype == torch.float32
        assert np.array_equal(item["trajectory"].numpy(), g.trajectory.path)
        assert item["frame_id"].item() == fid and item["goal_index"].item() == gi
        assert np.array_equal(item["goal_position"].numpy(), np.asarray(g.waypoint, dtype=np.float32))
        # Only the item's own modality carries the goal.
        assert item["text"] == (g.label if m == "text" else "")
        if m == "box":
            assert np.allclose(item["box"].numpy(), np.asarray(g.box, dtype=np.float32))
        else:
            assert not item["box"].any()
        if m == "wp":
            assert np.array_equal(item["waypoint"].numpy(), np.asarray(g.waypoint, dtype=np.float32))
        else:
            assert not item["waypoint"].any()
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_options(shard_dir: Path) -> None:
    bench = vega_bench.open(shard_dir)
    ds = VegaDataset(shard_dir, modalities=("wp",), image_size=(120, 160), traj_stride=5,
                     image_dtype=torch.float32, include_esdf=True)
    assert len(ds) == len(expected_items(bench, ("wp",)))
    item = ds[0]
    assert item["image"].shape == (3, 120, 160) and item["image"].dtype == torch.float32
    assert 0.0 <= item["image"].min() and item["image"].max() <= 1.0
    assert item["trajectory"].shape == (101, 2)
    f = bench[item["frame_id"].item()]
    assert np.array_equal(item["trajectory"].numpy(), f.goal(item["goal_index"].item()).trajectory.path[::5])
    assert item["esdf"].shape == f.esdf.shape
    boxes = VegaDataset(shard_dir, modalities=("box",), image_size=(120, 160))
    if len(boxes):
        b = boxes[0]
        f = bench[b["frame_id"].item()]
        x1, y1, x2, y2 = f.goal(b["goal_index"].item()).box
        sx, sy = 160 / f.width, 120 / f.height
        assert np.allclose(b["box"].numpy(), [x1 * sx, y1 * sy, x2 * sx, y2 * sy], rtol=1e-6)
    only = VegaDataset(shard_dir, frame_ids=[bench.frame_ids[0]])
    assert {only.item_key(i)[0] for i in range(len(only))} == {bench.frame_ids[0]}
    with pytest.raises(ValueError):
        VegaDataset(shard_dir, modalities=("image",))
    with pytest.raises(ValueError):
        VegaDataset(shard_dir, traj_stride=0)


def test_pickling_drops_the_native_handle(shard_dir: Path) -> None:
    ds = VegaDataset(shard_dir)
    _ = ds[0]
    state = ds.__getstate__()
    assert state["_bench"] is None and not state["_cache"]
    again = pickle.loads(pickle.dumps(ds))
    assert torch.equal(again[0]["image"], ds[0]["image"])


@pytest.mark.parametrize("context", ["fork", "spawn"])
def test_two_worker_dataloader(shard_dir: Path, context: str) -> None:
    ds = VegaDataset(shard_dir, image_size=(96, 128), traj_stride=2)
    loader = DataLoader(ds, batch_size=4, num_workers=2, collate_fn=collate, multiprocessing_context=context)
    n = 0
    keys = []
    for batch in loader:
        b = batch["image"].shape[0]
        assert batch["image"].shape == (b, 3, 96, 128) and batch["image"].dtype == torch.uint8
        assert batch["trajectory"].shape == (b, 251, 2)
        assert batch["trajectory_mask"].shape == (b, 251) and batch["trajectory_mask"].all()
        assert batch["box"].shape == (b, 4) and batch["waypoint"].shape == (b, 2)
        assert batch["modality"].shape == (b,) and batch["modality"].dtype == torch.int64
        assert isinstance(batch["text"], list) and len(batch["text"]) == b
        assert all(isinstance(t, str) for t in batch["text"])
        keys += list(zip(batch["frame_id"].tolist(), batch["goal_index"].tolist(), batch["modality_name"]))
        n += b
    assert n == len(ds)
    assert keys == [ds.item_key(i) for i in range(len(ds))]


def test_collate_pads_trajectories_of_different_lengths() -> None:
    a = {"trajectory": torch.zeros(3, 2), "text": "a", "modality": torch.tensor(0)}
    b = {"trajectory": torch.ones(5, 2), "text": "b", "modality": torch.tensor(2)}
    out = collate([a, b])
    assert out["trajectory"].shape == (2, 5, 2)
    assert out["trajectory_mask"].tolist() == [[True] * 3 + [False] * 2, [True] * 5]
    assert out["text"] == ["a", "b"] and out["modality"].tolist() == [0, 2]
