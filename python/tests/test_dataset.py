"""`vega_bench.torch.VegaDataset`: one item per (frame, goal, modality), correctly shaped tensors through a
2-worker DataLoader, no Rust handle pickled; how it reads (the byte-budgeted chunk cache, the read-ahead
pipeline in order and along a `FrameGroupedSampler`, forking while it builds), every path giving exactly
the items of the plain synchronous one."""

from __future__ import annotations

import pickle
import time
from pathlib import Path
from typing import Any, Dict

import numpy as np
import pytest

import vega_bench
from conftest import skip_or_fail

try:
    import torch
    from torch.utils.data import DataLoader

    from vega_bench.torch import FrameGroupedSampler, VegaDataset, collate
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


def _assert_batches_equal(a: Dict[str, Any], b: Dict[str, Any]) -> None:
    assert sorted(a) == sorted(b)
    for k, v in a.items():
        if isinstance(v, torch.Tensor):
            assert v.dtype == b[k].dtype and torch.equal(v, b[k]), k
        else:
            assert v == b[k], k


def _assert_items_equal(a, b) -> None:
    assert list(a) == list(b)
    for k in a:
        if isinstance(a[k], torch.Tensor):
            assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
        else:
            assert a[k] == b[k], k


@pytest.mark.parametrize("opts", [{}, {"image_size": (60, 80), "traj_stride": 7, "include_esdf": True,
                                       "image_dtype": torch.float32, "modalities": ("box", "wp")}])
def test_cache_read_ahead_and_batches_agree(shard_dir: Path, opts) -> None:
    """Items are the same however they are reached: in order with read-ahead on two threads, backwards
    through a one-frame cache (every frame evicted and decoded again), or gathered as a batch."""
    plain = VegaDataset(shard_dir, decode_threads=1, read_ahead=0, **opts)
    ahead = VegaDataset(shard_dir, decode_threads=2, read_ahead=2, **opts)
    tiny = VegaDataset(shard_dir, cache_frames=1, read_ahead=0, **opts)
    n = len(plain)
    ref = [plain[i] for i in range(n)]
    for i in range(n):
        _assert_items_equal(ahead[i], ref[i])
    for i in reversed(range(n)):
        _assert_items_equal(tiny[i], ref[i])
    assert len(tiny._cache) == 1
    idx = [n - 1, 0, 3, 3, n // 2, 1]
    batched = collate(VegaDataset(shard_dir, **opts).__getitems__(idx))
    _assert_batches_equal(collate([ref[i] for i in idx]), batched)
    # Another collate_fn gets the items themselves.
    lazy = VegaDataset(shard_dir, **opts).__getitems__(idx)
    assert len(lazy) == len(idx)
    for j, i in enumerate(idx):
        _assert_items_equal(lazy[j], ref[i])


def test_default_collate_and_transform(shard_dir: Path) -> None:
    ds = VegaDataset(shard_dir, image_size=(48, 64))
    batch = next(iter(DataLoader(ds, batch_size=5)))  # torch's default_collate
    ref = collate([ds[i] for i in range(5)])
    for k in ("image", "modality", "box", "waypoint", "trajectory", "goal_position", "frame_id", "goal_index"):
        assert torch.equal(batch[k], ref[k]), k
    assert batch["text"] == ref["text"] and batch["modality_name"] == ref["modality_name"]
    tr = VegaDataset(shard_dir, image_size=(48, 64), transform=lambda it: {"t": it["trajectory"][-1]})
    out = next(iter(DataLoader(tr, batch_size=4)))
    assert torch.equal(out["t"], ref["trajectory"][:4, -1])


def test_frame_tuples_rows_are_the_items(shard_dir: Path) -> None:
    ds = VegaDataset(shard_dir, traj_stride=3, include_esdf=True)
    fid = ds.frame_ids[1]
    ft = ds.frame_tuples(fid)
    rows = ds.frame_items(fid)
    assert len(rows) > 0 and ft["modality"].shape == (len(rows),) and ft["frame_id"] == fid
    assert ft["image"].shape[0] == 3 and ft["trajectory_mask"].all()
    for k, i in enumerate(rows):
        it = ds[i]
        assert ds.item_key(i)[0] == fid
        assert torch.equal(it["image"], ft["image"]) and torch.equal(it["esdf"], ft["esdf"])
        for key in ("modality", "box", "waypoint", "goal_position", "goal_index"):
            assert torch.equal(it[key], ft[key][k]), key
        assert torch.equal(it["trajectory"], ft["trajectory"][k])
        assert it["text"] == ft["text"][k] and it["modality_name"] == ft["modality_name"][k]
    assert ds.frame_items(10**9) == range(0)
    with pytest.raises(KeyError):
        ds.frame_tuples(10**9)


def test_frame_grouped_sampler(shard_dir: Path) -> None:
    ds = VegaDataset(shard_dir)
    s = FrameGroupedSampler(ds, seed=3)
    order = list(s)
    assert len(s) == len(ds) and sorted(order) == list(range(len(ds)))
    # Each frame's items are consecutive: the frame id changes n_frames - 1 times.
    fids = [ds.item_key(i)[0] for i in order]
    assert sum(a != b for a, b in zip(fids, fids[1:])) == ds.n_frames - 1
    assert list(FrameGroupedSampler(ds, seed=3)) == order  # seeded
    s.set_epoch(1)
    assert list(s) != order and sorted(s) == list(range(len(ds)))
    assert list(FrameGroupedSampler(ds, shuffle=False)) == list(range(len(ds)))
    # Runs of frames: every run of 2 consecutive frames is yielded together.
    assert ds.frames_per_chunk >= 1
    blocks = list(FrameGroupedSampler(ds, seed=3, block_frames=2))
    assert sorted(blocks) == list(range(len(ds)))
    pos = {f: p for p, f in enumerate(ds.frame_ids)}
    runs = [pos[ds.item_key(i)[0]] // 2 for i in blocks]
    assert sum(a != b for a, b in zip(runs, runs[1:])) == (ds.n_frames + 1) // 2 - 1
    with pytest.raises(ValueError):
        FrameGroupedSampler(ds, block_frames=0)
    loader = DataLoader(ds, batch_size=8, sampler=FrameGroupedSampler(ds, seed=3), collate_fn=collate)
    got = [k for b in loader for k in zip(b["frame_id"].tolist(), b["goal_index"].tolist(), b["modality_name"])]
    assert got == [ds.item_key(i) for i in order]


def test_images_match_pillow(shard_dir: Path) -> None:
    """The Rust decoder and resize agree with Pillow (libjpeg-turbo, BILINEAR) within JPEG tolerance."""
    try:
        import io

        from PIL import Image
    except ImportError as e:
        skip_or_fail(f"Pillow is not installed ({e}); pip install pillow")
    bench = vega_bench.open(shard_dir)
    for size in [None, (240, 320), (120, 160), (100, 100)]:
        ds = VegaDataset(shard_dir, image_size=size)
        for fid in ds.frame_ids[:2]:
            img = Image.open(io.BytesIO(bench.frame(fid, image="jpeg").jpeg)).convert("RGB")
            if size is not None:
                img = img.resize((size[1], size[0]), Image.BILINEAR)
            ref = torch.from_numpy(np.array(img)).permute(2, 0, 1).int()
            ours = ds.frame_tuples(fid)["image"]
            assert ours.shape == ref.shape and ours.dtype == torch.uint8
            # The dataset's path (decoded into reused buffers, SIMD planar) gives exactly Bench.frame's pixels.
            same = torch.from_numpy(bench.frame(fid, image_size=size, grids=False).rgb).permute(2, 0, 1)
            assert torch.equal(ours, same), (size, fid)
            d = (ours.int() - ref).abs()
            assert d.float().mean() < 1.0 and d.max() <= 8, (size, float(d.float().mean()), int(d.max()))


def test_dataset_errors_are_python_exceptions(shard_dir: Path, shard_files, tmp_path: Path) -> None:
    native = vega_bench.open(shard_dir)._native
    fid = native.frame_ids()[0]
    with pytest.raises(ValueError):
        native.frame_tuples([fid], ["wp"], (0, 10))
    with pytest.raises(ValueError):
        native.frame_tuples([fid], ["wp"], None, 0)
    with pytest.raises(ValueError, match="modality"):
        native.frame_tuples([fid], ["image"])
    assert native.frame_tuples([10**9], ["wp"]) == [None]
    with pytest.raises(ValueError):
        VegaDataset(shard_dir, decode_threads=0)
    with pytest.raises(ValueError):
        VegaDataset(shard_dir, read_ahead=-1)
    # A damaged shard: opening it, listing its items or decoding a batch raises VegaError naming the file.
    from conftest import copy_shard

    p = copy_shard(shard_files[0], tmp_path)
    data = bytearray(p.read_bytes())
    for i in range(len(data) // 3, len(data) // 3 + 64):
        data[i] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(vega_bench.VegaError) as ei:
        ds = VegaDataset(p)
        for _ in DataLoader(ds, batch_size=len(ds), collate_fn=collate):
            pass
    assert str(p) in str(ei.value)
    # Item by item, the damaged frames come from the read-ahead pipeline's workers: the same error.
    with pytest.raises(vega_bench.VegaError) as ei:
        ds = VegaDataset(p, read_ahead=3)
        for i in range(len(ds)):
            ds[i]
    assert str(p) in str(ei.value) and "frame" in str(ei.value)


def test_unique_images_batches(shard_dir: Path) -> None:
    import functools

    ds = VegaDataset(shard_dir, image_size=(48, 64), include_esdf=True)
    n = len(ds)
    idx = [n - 1, 0, 1, n - 2, 2]
    full = collate(ds.__getitems__(idx))
    uniq = collate(ds.__getitems__(idx), unique_images=True)
    from_list = collate([ds[i] for i in idx], unique_images=True)
    n_frames = len({ds.item_key(i)[0] for i in idx})
    assert uniq["image"].shape == (n_frames, 3, 48, 64) and uniq["image_index"].dtype == torch.int64
    assert torch.equal(uniq["image"][uniq["image_index"]], full["image"])
    assert torch.equal(uniq["esdf"][uniq["image_index"]], full["esdf"])
    assert sorted(uniq) == sorted(from_list) == sorted(list(full) + ["image_index"])
    for k, v in uniq.items():
        if isinstance(v, torch.Tensor):
            assert torch.equal(v, from_list[k]), k
            if k not in ("image", "image_index", "esdf"):
                assert torch.equal(v, full[k]), k
        else:
            assert v == from_list[k] == full[k], k
    loader = DataLoader(ds, batch_size=7, collate_fn=functools.partial(collate, unique_images=True), num_workers=0)
    assert sum(b["image_index"].shape[0] for b in loader) == n


# -- read paths: chunk cache, read-ahead, the background pipeline ------------------------------------------------

class _Counting:
    """Stands in for a bench's native handle and counts the frames each build path decodes."""

    def __init__(self, native: Any) -> None:
        self._native = native
        self.sync_frames = 0
        self.async_frames = 0

    def frame_tuples(self, ids, *args, **kw):
        if kw.get("background"):
            self.async_frames += len(ids)
        else:
            self.sync_frames += len(ids)
        return self._native.frame_tuples(ids, *args, **kw)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._native, name)


def _counting(ds: VegaDataset) -> _Counting:
    bench = ds._open()
    c = _Counting(bench._native)
    bench._native = c  # type: ignore[assignment]
    return c


def _first_items(ds: VegaDataset, order) -> list:
    return [ds.frame_items(ds.frame_ids[p]).start for p in order]


def test_shuffled_frames_decompress_each_chunk_once(chunked_dir: Path) -> None:
    ref = VegaDataset(chunked_dir, read_ahead=0, image_size=(24, 32))
    n_chunks = sum(s["n_chunks"] for s in ref._open().shards)
    assert n_chunks >= 3, n_chunks
    order = np.random.default_rng(0).permutation(ref.n_frames).tolist() * 2
    ds = VegaDataset(chunked_dir, read_ahead=0, image_size=(24, 32))
    items = [ds[i] for i in _first_items(ds, order)]
    st = ds._open()._native.read_stats()
    # Listing the items and two shuffled passes: every chunk decompressed at most once.
    assert st["chunks_decompressed"] <= n_chunks, st
    assert st["cached_bytes"] > 0 and st["chunk_cache_hits"] > 0
    assert ds._open()._native.chunk_cache_bytes == 64 << 20
    # The former behaviour (only the two chunks used last): the same order decompresses far more.
    small = VegaDataset(chunked_dir, read_ahead=0, image_size=(24, 32), chunk_cache_mb=0)
    small_items = [small[i] for i in _first_items(small, order)]
    assert small._open()._native.read_stats()["chunks_decompressed"] > 2 * n_chunks
    for a, b in zip(items, small_items):
        assert torch.equal(a["image"], b["image"]) and torch.equal(a["trajectory"], b["trajectory"])


def test_chunk_cache_survives_moving_between_shards(shard_dir: Path) -> None:
    """Frames of two shards interleaved: each shard's chunks stay cached (Bench.read_frame alone keeps
    one shard's chunks)."""
    ds = VegaDataset(shard_dir, read_ahead=0, image_size=(24, 32))
    shards = ds._open().shards
    assert len(shards) >= 2
    n_chunks = sum(s["n_chunks"] for s in shards)
    first, last = 0, ds.n_frames - 1
    for _ in range(3):
        for p in (first, last):
            ds._cache.clear()
            ds[ds.frame_items(ds.frame_ids[p]).start]
    assert ds._open()._native.read_stats()["chunks_decompressed"] <= n_chunks


def _handed_out(st: Dict[str, int]) -> int:
    return st["taken_ready"] + st["waited"] + st["built_by_caller"]


def test_read_ahead_in_order_builds_in_the_background(chunked_dir: Path) -> None:
    ref = VegaDataset(chunked_dir, read_ahead=0, decode_threads=1, background=False)
    ds = VegaDataset(chunked_dir, read_ahead=2, decode_threads=2)
    c = _counting(ds)
    for i in range(len(ds)):
        _assert_items_equal(ds[i], ref[i])
    st = ds._pipeline.stats()
    # Every frame came from the pipeline once (none from the synchronous path); the first was built when
    # asked for, and the reference's decoding left the workers time to build most of the others ahead.
    assert c.sync_frames == 0 and _handed_out(st) == ds.n_frames, st
    assert st["built_by_caller"] >= 1 and st["taken_ready"] + st["waited"] >= ds.n_frames // 2, st
    assert st["built_ahead"] == st["taken_ready"] + st["waited"] + st["discarded"] + st["ready"], st


def test_read_ahead_follows_the_frame_grouped_sampler(chunked_dir: Path) -> None:
    opts = dict(image_size=(48, 64), traj_stride=5)
    ref = VegaDataset(chunked_dir, read_ahead=0, background=False, **opts)
    ds = VegaDataset(chunked_dir, read_ahead=2, **opts)
    c = _counting(ds)
    got = list(DataLoader(ds, batch_size=16, sampler=FrameGroupedSampler(ds, seed=4), collate_fn=collate))
    want = list(DataLoader(ref, batch_size=16, sampler=FrameGroupedSampler(ref, seed=4), collate_fn=collate))
    assert len(got) == len(want)
    for a, b in zip(got, want):
        _assert_batches_equal(a, b)
    # The sampler announced its next frames: frames after the first came from the read-ahead, and each
    # frame was handed out once.
    st = ds._pipeline.stats()
    assert c.sync_frames == 0 and _handed_out(st) == ds.n_frames, st
    assert st["taken_ready"] + st["waited"] >= 1, st


def _collate_noting_the_pipeline(batch: Any) -> Dict[str, Any]:
    """collate, plus whether the dataset (in a DataLoader worker) made a read-ahead pipeline."""
    out = collate(batch)
    info = torch.utils.data.get_worker_info()
    out["pipeline"] = info is not None and info.dataset._pipeline is not None
    return out


def test_no_pipeline_without_background_or_read_ahead_or_inside_workers(chunked_dir: Path) -> None:
    for kw in ({"background": False}, {"read_ahead": 0}):
        ds = VegaDataset(chunked_dir, **kw)
        c = _counting(ds)
        for i in range(len(ds)):
            ds[i]
        assert ds._pipeline is None, kw
        assert c.sync_frames == ds.n_frames, kw  # the synchronous read-ahead decodes each frame once
    batches = list(DataLoader(VegaDataset(chunked_dir, image_size=(24, 32)), batch_size=32, num_workers=2,
                              collate_fn=_collate_noting_the_pipeline))
    assert sum(b["modality"].shape[0] for b in batches) == len(ds)
    assert not any(b["pipeline"] for b in batches)


def test_forking_while_the_pipeline_builds(chunked_dir: Path) -> None:
    """DataLoader workers forked while the parent's pipeline has frames in flight: the workers read on
    their own (no lock inherited from a worker thread), and the parent's pipeline goes on afterwards."""
    opts = dict(image_size=(24, 32))
    ds = VegaDataset(chunked_dir, read_ahead=6, **opts)
    ref = VegaDataset(chunked_dir, background=False, **opts)
    for i in range(3):
        ds[i]
    assert ds._pipeline is not None
    got = list(DataLoader(ds, batch_size=16, num_workers=2, collate_fn=_collate_noting_the_pipeline,
                          multiprocessing_context="fork"))
    want = list(DataLoader(ref, batch_size=16, collate_fn=collate))
    assert len(got) == len(want) and not any(b.pop("pipeline") for b in got)
    for a, b in zip(got, want):
        _assert_batches_equal(a, b)
    for i in range(len(ds)):
        _assert_items_equal(ds[i], ref[i])


def test_pipeline_matches_the_synchronous_build(shard_dir: Path) -> None:
    native = vega_bench.open(shard_dir)._native
    ids = native.frame_ids()
    missing = 10**9
    args = (["text", "wp"], (30, 40), 3, True)
    want = dict(zip(ids, native.frame_tuples(ids, *args, 2)))

    def check(got_list: list, id_list: list) -> None:
        assert len(got_list) == len(id_list)
        for fid, a in zip(id_list, got_list):
            if fid == missing:
                assert a is None
                continue
            b = want[fid]
            assert sorted(a) == sorted(b)
            for k in a:
                if isinstance(a[k], np.ndarray):
                    assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), (fid, k)
                else:
                    assert a[k] == b[k], (fid, k)

    pipe = native.pipeline(*args, threads=2, window=3)
    assert pipe.threads == 2
    order = ids[::-1]
    pipe.schedule(order + [missing])
    # The workers fill the window (3 frames) and stop there.
    deadline = time.monotonic() + 60
    while pipe.stats()["ready"] < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)
    st = pipe.stats()
    assert st["ready"] == st["built_ahead"] == 3, st
    check(pipe.take(order[:2]), order[:2])
    assert pipe.stats()["taken_ready"] == 2
    check(pipe.take([missing]), [missing])
    check(pipe.take(order[2:]), order[2:])
    # Listed twice in one call, and frames nobody scheduled: built by the caller.
    check(pipe.take([ids[0], ids[0], ids[-1]]), [ids[0], ids[0], ids[-1]])
    st = pipe.stats()
    assert st["built_by_caller"] >= 2 and st["ready"] == 0, st
    assert st["taken_ready"] + st["waited"] + st["built_by_caller"] == len(ids) + 1 + 2, st
    # A new plan drops what the old one built and nobody took.
    pipe.schedule(ids)
    pipe.schedule([])
    # Paused (as before a fork), a scheduled frame is built by the caller rather than waited for.
    pipe.pause()
    pipe.schedule(ids)
    check(pipe.take(ids[-1:]), ids[-1:])
    pipe.resume()
    check(pipe.take(ids), ids)
    with pytest.raises(ValueError, match="traj_stride"):
        native.pipeline(["wp"], None, 0)
    with pytest.raises(ValueError, match="window"):
        native.pipeline(["wp"], window=0)
    with pytest.raises(ValueError, match="modality"):
        native.pipeline(["image"])


def test_chunk_cache_option_is_checked(shard_dir: Path) -> None:
    with pytest.raises(ValueError, match="chunk_cache_mb"):
        VegaDataset(shard_dir, chunk_cache_mb=-1)
    ds = VegaDataset(shard_dir, chunk_cache_mb=8)
    assert ds._open()._native.chunk_cache_bytes == 8 << 20
    st = ds._open()._native.read_stats()
    assert set(st) == {"chunks_decompressed", "chunk_cache_hits", "bytes_read", "cached_bytes"}
