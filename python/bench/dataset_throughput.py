"""Frames per second of `vega_bench.torch.VegaDataset` against reading the same shards in pure Python with
the stock `mcap` + `mcap-protobuf-support` packages.

Both sides decode everything a training item needs from every frame: the JPEG image to an H×W×3 uint8
array, the ESDF and class grids to x-major arrays, and the goals and trajectories to arrays. The pure-Python
reader is given every advantage: it reads only the five topics it needs, decodes the JPEG with Pillow
(libjpeg-turbo) and grids with `np.frombuffer`. The dataset side builds every (frame, goal, modality) item
as torch tensors on top. Each pass is timed from opening the files; the medians of `--repeats` passes are
printed with their ratio.

    python python/bench/dataset_throughput.py out/ --repeats 5
"""

from __future__ import annotations

import argparse
import io
import statistics
import time
from pathlib import Path
from typing import Dict, List

import numpy as np

TOPICS = ["/camera/image", "/bev/esdf", "/bev/classes", "/vega/frame", "/vega/goals"]
FRAME_PERIOD_NS = 100_000_000


def shard_files(path: Path) -> List[Path]:
    return sorted(path.glob("shard-*.mcap")) if path.is_dir() else [path]


def pure_python_pass(files: List[Path], all_topics: bool = False) -> int:
    """Decodes every accepted frame with mcap + mcap-protobuf-support + Pillow; returns the frame count.
    `all_topics` decodes every channel, as a reader that does not filter would (the Foxglove scene and
    annotation messages too); by default only the five topics a training item needs are decoded."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    from PIL import Image

    n = 0
    for p in files:
        with open(p, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            pending: Dict[int, Dict[str, object]] = {}
            for _schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=None if all_topics else TOPICS, log_time_order=False):
                if channel.topic not in TOPICS:
                    continue
                fid = message.log_time // FRAME_PERIOD_NS
                parts = pending.setdefault(fid, {})
                parts[channel.topic] = decoded
                if len(parts) < len(TOPICS):
                    continue
                del pending[fid]
                info = parts["/vega/frame"]
                rgb = np.asarray(Image.open(io.BytesIO(parts["/camera/image"].data)).convert("RGB"))
                assert rgb.shape == (info.image_height, info.image_width, 3)
                nx, ny = info.grid.nx, info.grid.ny
                esdf = np.ascontiguousarray(np.frombuffer(parts["/bev/esdf"].data, dtype=np.float32).reshape(ny, nx).T)
                classes = np.ascontiguousarray(np.frombuffer(parts["/bev/classes"].data, dtype=np.uint8).reshape(ny, nx).T)
                goals = parts["/vega/goals"]
                for g, t in zip(goals.goals, goals.trajectories):
                    _ = (g.index, g.kind, g.label, (g.box.x1, g.box.y1, g.box.x2, g.box.y2), (g.waypoint_x, g.waypoint_y))
                    _path = np.asarray(t.path_100hz, dtype=np.float32).reshape(-1, 2)
                    _poses = np.asarray(t.poses, dtype=np.float32).reshape(-1, 3)
                    _controls = np.asarray(t.controls, dtype=np.float32).reshape(-1, 2)
                assert esdf.shape == classes.shape == (nx, ny)
                n += 1
    return n


def dataset_pass(path: Path, workers: int) -> int:
    """Builds every item of a fresh VegaDataset (opening included); returns the frame count."""
    from vega_bench.torch import VegaDataset, collate

    ds = VegaDataset(path, include_esdf=True)
    if workers == 0:
        for i in range(len(ds)):
            ds[i]
    else:
        from torch.utils.data import DataLoader

        for _ in DataLoader(ds, batch_size=32, num_workers=workers, collate_fn=collate):
            pass
    return ds.n_frames


def bench_pass(path: Path) -> int:
    """Reads every frame through `vega_bench.Bench` (all arrays, no torch)."""
    import vega_bench

    n = 0
    for f in vega_bench.open(path):
        assert f.rgb is not None
        n += 1
    return n


def timed(fn, *args) -> float:
    t0 = time.perf_counter()
    n = fn(*args)
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path", type=Path, help="a shard or a directory of shards")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers for the dataset (0: in-process)")
    a = ap.parse_args()
    files = shard_files(a.path)
    pure = [timed(pure_python_pass, files) for _ in range(a.repeats)]
    pure_all = [timed(pure_python_pass, files, True) for _ in range(a.repeats)]
    bench = [timed(bench_pass, a.path) for _ in range(a.repeats)]
    ds = [timed(dataset_pass, a.path, a.workers) for _ in range(a.repeats)]
    mp, mb, md = statistics.median(pure), statistics.median(bench), statistics.median(ds)
    ma = statistics.median(pure_all)
    print(f"pure Python, every topic decoded:                    {ma:8.1f} frames/s (median of {a.repeats})")
    print(f"pure Python (mcap + mcap-protobuf-support + Pillow): {mp:8.1f} frames/s (the 5 topics needed)")
    print(f"vega_bench.Bench iteration:                          {mb:8.1f} frames/s  ({mb / mp:.1f}x)")
    print(f"vega_bench.torch.VegaDataset (workers={a.workers}):             {md:8.1f} frames/s  ({md / mp:.1f}x; "
          f"{md / ma:.1f}x the every-topic reader)")


if __name__ == "__main__":
    main()
