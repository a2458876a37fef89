"""Throughput of `vega_bench.torch.VegaDataset` against the same training tuples read with the stock `mcap` +
`mcap-protobuf-support` packages and Pillow, in pure Python.

The baseline is what a researcher would write to get the paper's tuples (I_t, g_j, m_j, y_j) from a shard
without vega_bench: iterate the MCAP messages in order (only the two topics the tuples need,
`/camera/image` and `/vega/goals`), decode each frame's JPEG once with Pillow (libjpeg-turbo), resize it
with Pillow's antialiased `BILINEAR` when the dataset resizes, make it a (3, H, W) uint8 tensor shared by
the frame's items, and for every goal and each of its modalities yield the same item dict as VegaDataset
(modality, text, box scaled to the image, waypoint, the 100 Hz path subsampled by `traj_stride`, goal
position, ids). Before timing, the first frames' items of both sides are compared: every field exactly,
the image within JPEG-decoder tolerance (the two IDCTs differ by a level or two; the two resize
implementations by about one).

Measured per configuration (medians of `--repeats` passes, each from opening the files):
  stock items        the baseline generator, item by item
  stock batches      the baseline's items in batches of 32 through `vega_bench.torch.collate`
  ours items         `ds[i]` for every item, in order (the default read-ahead pipeline: Rust worker threads
                     build the next frames while Python consumes the current ones)
  ours items sync    the same with VegaDataset(background=False): the next `read_ahead` frames decoded in
                     the same call as the one asked for (what DataLoader workers do)
  ours batches       DataLoader(batch_size=32, collate_fn=collate), in-process, in order
  ours batches sync  the same with VegaDataset(background=False)
  ours grouped       DataLoader with FrameGroupedSampler (frames shuffled, each frame's items together)
  ours grouped unique  the same with `collate(unique_images=True)`: each frame's image once per batch
  ours grouped chunks  FrameGroupedSampler(block_frames=ds.frames_per_chunk): runs of frames that share a
                     compressed chunk stay together (each chunk decompressed about once per pass)
  ours item-shuffle  DataLoader(shuffle=True) over items (every item of a batch from another frame)
  ours N workers     `ours batches` with N DataLoader worker processes (`--workers N`, wall clock only)
Frames/s and items (tuples)/s are given by wall clock and by process CPU time (all threads of the process).
On a shared machine the CPU-time numbers are the steadier ones for in-process readers; the wall-clock
ones are what parallel decoding (Rust threads, the read-ahead pipeline, workers) improves, and what the goal is about
(frames/s on the machine): the stock reader runs on one core, VegaDataset on all of them.

    python python/bench/dataset_throughput.py out/ --repeats 5 --workers 2
"""

from __future__ import annotations

import argparse
import io
import statistics
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import torch

MODALITY_NAMES = {1: "text", 2: "box", 3: "wp"}  # vega.Modality enum values
MODALITY_IDS = {"text": 0, "box": 1, "wp": 2}


def shard_files(path: Path) -> List[Path]:
    return sorted(path.glob("shard-*.mcap")) if path.is_dir() else [path]


def stock_items(files: Sequence[Path], image_size: Optional[Tuple[int, int]], traj_stride: int,
                modalities: Sequence[str] = ("text", "box", "wp")) -> Iterator[Dict[str, Any]]:
    """The training tuples with the stock packages only (see the module docstring)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    from PIL import Image

    for p in files:
        with open(p, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            pending: Dict[int, Dict[str, Any]] = {}
            for _schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=["/camera/image", "/vega/goals"], log_time_order=True):
                parts = pending.setdefault(message.log_time, {})
                parts[channel.topic] = decoded
                if len(parts) < 2:
                    continue
                del pending[message.log_time]
                goals = parts["/vega/goals"]
                img = Image.open(io.BytesIO(parts["/camera/image"].data)).convert("RGB")
                width, height = img.size
                if image_size is not None and (height, width) != image_size:
                    img = img.resize((image_size[1], image_size[0]), Image.BILINEAR)
                image = torch.from_numpy(np.asarray(img)).permute(2, 0, 1).contiguous()
                sy, sx = image.shape[1] / height, image.shape[2] / width
                for g, t in zip(goals.goals, goals.trajectories):
                    path = np.asarray(t.path_100hz, dtype=np.float32).reshape(-1, 2)[::traj_stride]
                    trajectory = torch.from_numpy(np.ascontiguousarray(path))
                    for m in (MODALITY_NAMES[v] for v in g.modalities):
                        if m not in modalities:
                            continue
                        box = torch.zeros(4, dtype=torch.float32)
                        if m == "box":
                            b = g.box
                            box = torch.tensor([b.x1 * sx, b.y1 * sy, b.x2 * sx, b.y2 * sy], dtype=torch.float32)
                        waypoint = torch.zeros(2, dtype=torch.float32)
                        if m == "wp":
                            waypoint = torch.tensor([g.waypoint_x, g.waypoint_y], dtype=torch.float32)
                        yield {
                            "image": image,
                            "modality": torch.tensor(MODALITY_IDS[m], dtype=torch.int64),
                            "modality_name": m,
                            "text": g.label if m == "text" else "",
                            "box": box,
                            "waypoint": waypoint,
                            "trajectory": trajectory,
                            "goal_position": torch.tensor([g.waypoint_x, g.waypoint_y], dtype=torch.float32),
                            "frame_id": torch.tensor(goals.frame_id, dtype=torch.int64),
                            "goal_index": torch.tensor(g.index, dtype=torch.int64),
                        }


def check_same_tuples(path: Path, image_size: Optional[Tuple[int, int]], traj_stride: int,
                      n_frames: int = 3) -> str:
    """Compares the first frames' items of both sides; raises AssertionError on a difference."""
    from vega_bench.torch import VegaDataset

    ds = VegaDataset(path, image_size=image_size, traj_stride=traj_stride)
    frames = set(ds.frame_ids[:n_frames])
    n, worst, mean_diff = 0, 0, []
    for i, s in enumerate(stock_items(shard_files(path), image_size, traj_stride)):
        if int(s["frame_id"]) not in frames:
            break
        o = ds[i]
        assert set(o) == set(s), (sorted(o), sorted(s))
        for k in s:
            if k == "image":
                assert o[k].shape == s[k].shape and o[k].dtype == s[k].dtype
                d = (o[k].int() - s[k].int()).abs()
                worst = max(worst, int(d.max()))
                mean_diff.append(float(d.float().mean()))
            elif isinstance(s[k], torch.Tensor):
                assert o[k].dtype == s[k].dtype and torch.equal(o[k], s[k]), (i, k, o[k], s[k])
            else:
                assert o[k] == s[k], (i, k, o[k], s[k])
        n += 1
    assert n > 0
    tol_max, tol_mean = (8, 1.0)
    assert worst <= tol_max and max(mean_diff) <= tol_mean, (worst, max(mean_diff))
    return f"{n} items of {len(frames)} frames identical; image |diff| max {worst}, mean {max(mean_diff):.3f}"


def batched(it: Iterator[Dict[str, Any]], size: int) -> Iterator[List[Dict[str, Any]]]:
    buf: List[Dict[str, Any]] = []
    for x in it:
        buf.append(x)
        if len(buf) == size:
            yield buf
            buf = []
    if buf:
        yield buf


def measure(fn: Callable[[], int], repeats: int) -> Tuple[float, float, int]:
    """Medians of wall and CPU seconds of `fn()` over `repeats` runs, and its item count."""
    walls, cpus, n = [], [], 0
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        n = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus), n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path", type=Path, help="a shard or a directory of shards")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers of the last row (0: skip it)")
    ap.add_argument("--batch-size", type=int, default=32)
    a = ap.parse_args()

    from torch.utils.data import DataLoader

    import vega_bench
    from vega_bench.torch import VegaDataset, collate

    torch.set_num_threads(1)
    # The baseline wraps Pillow's read-only buffer without a copy (np.asarray); torch warns about that once.
    warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
    files = shard_files(a.path)
    n_frames = len(vega_bench.open(a.path))
    bs = a.batch_size
    print(f"{a.path}: {n_frames} frames, {len(files)} shards; medians of {a.repeats} passes; "
          f"torch threads 1; machine may be shared: rough numbers")

    for image_size, stride in [(None, 1), ((240, 320), 5)]:
        print(f"\nimage_size={image_size}, traj_stride={stride}: {check_same_tuples(a.path, image_size, stride)}")

        def ds(**kw: Any) -> VegaDataset:
            return VegaDataset(a.path, image_size=image_size, traj_stride=stride, **kw)

        def loader_pass(ds_kw: Optional[Dict[str, Any]] = None, **kw: Any) -> Callable[[], int]:
            def run() -> int:
                n = 0
                for b in DataLoader(ds(**(ds_kw or {})), batch_size=bs, collate_fn=collate, **kw):
                    n += b["modality"].shape[0]
                return n
            return run

        def stock() -> int:
            return sum(1 for _ in stock_items(files, image_size, stride))

        def stock_batches() -> int:
            return sum(collate(b)["modality"].shape[0] for b in batched(stock_items(files, image_size, stride), bs))

        def ours_items(**kw: Any) -> Callable[[], int]:
            def run() -> int:
                d = ds(**kw)
                for i in range(len(d)):
                    d[i]
                return len(d)
            return run

        def stock_unique() -> int:
            return sum(collate(b, unique_images=True)["modality"].shape[0]
                       for b in batched(stock_items(files, image_size, stride), bs))

        # (name, pass, the stock row it is compared with, CPU time meaningful)
        rows: List[Tuple[str, Callable[[], int], str, bool]] = [
            ("stock items", stock, "stock items", True),
            ("stock batches", stock_batches, "stock batches", True),
            ("stock batches unique", stock_unique, "stock batches unique", True),
            ("ours items", ours_items(), "stock items", True),
            ("ours items sync", ours_items(background=False), "stock items", True),
            ("ours batches", loader_pass(), "stock batches", True),
            ("ours batches sync", loader_pass({"background": False}), "stock batches", True),
            ("ours grouped", lambda: _grouped(ds, bs, False), "stock batches", True),
            ("ours grouped unique", lambda: _grouped(ds, bs, True), "stock batches unique", True),
            ("ours grouped chunks", lambda: _grouped(ds, bs, False, chunks=True), "stock batches", True),
            ("ours item-shuffle", loader_pass(shuffle=True, generator=torch.Generator().manual_seed(0)),
             "stock batches", True),
        ]
        if a.workers > 0:
            rows.append((f"ours {a.workers} workers", loader_pass(num_workers=a.workers), "stock batches", False))
        base: Dict[str, Tuple[float, float]] = {}
        print(f"  {'reader':<22} {'frames/s':>9} {'items/s':>9} {'vs':>6}   {'CPU frames/s':>12} {'vs':>6}   vs")
        for name, fn, ref, cpu_ok in rows:
            wall, cpu, n_items = measure(fn, a.repeats)
            fw, fc = n_frames / wall, n_frames / cpu
            base.setdefault(name, (fw, fc))
            bw, bc = base[ref]
            cpu_txt = f"{fc:12.1f} {fc / bc:5.1f}x" if cpu_ok else f"{'-':>12} {'':>6}"
            print(f"  {name:<22} {fw:9.1f} {n_items / wall:9.0f} {fw / bw:5.1f}x   {cpu_txt}   {ref}")


def _grouped(make: Callable[[], Any], bs: int, unique_images: bool, chunks: bool = False) -> int:
    import functools

    from torch.utils.data import DataLoader

    from vega_bench.torch import FrameGroupedSampler, collate

    d = make()
    n = 0
    fn = functools.partial(collate, unique_images=unique_images)
    sampler = FrameGroupedSampler(d, seed=0, block_frames=d.frames_per_chunk if chunks else 1)
    for b in DataLoader(d, batch_size=bs, sampler=sampler, collate_fn=fn):
        n += b["modality"].shape[0]
    return n


if __name__ == "__main__":
    main()
