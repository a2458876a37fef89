"""PyTorch access to VEGA-Bench: the paper's training tuples ``(I_t, g_j, m_j, y_j)`` as a map-style dataset.

>>> from torch.utils.data import DataLoader
>>> from vega_bench.torch import VegaDataset, collate
>>> ds = VegaDataset("out/", image_size=(240, 320), traj_stride=5)
>>> loader = DataLoader(ds, batch_size=32, num_workers=4, collate_fn=collate)
>>> batch = next(iter(loader))
>>> batch["image"].shape, batch["trajectory"].shape, batch["text"][:2]

One item per (frame, goal, modality), in frame id, goal index, modality order (text, box, wp). Each
process opens its own shard readers on first access (the Rust handles are never pickled), so the dataset
works with any number of DataLoader workers and either start method (fork or spawn).

Speed: Rust builds the tuples of a whole frame at once, without the GIL — the JPEG decoded once, resized
(SIMD antialiased bilinear) and made planar, every item's goal and subsampled trajectory stacked into
arrays — and a small per-process frame cache serves the frame's items as tensor views. A DataLoader
batch is built in one go (``__getitems__``): its frames are read and decoded in parallel on Rust threads
and the batch is gathered from them (``collate`` gathers it without per-item work). Decompressed MCAP
chunks stay cached within ``chunk_cache_mb`` per process, across shards, so a shuffled epoch does not
decompress a chunk per frame. Outside DataLoader workers, a read-ahead pipeline of Rust worker threads
(``background=True``, the default) builds the frames expected next (the next ones in order, or the next
ones of a :class:`FrameGroupedSampler`) while Python consumes the current ones, and decompresses the
next chunk before a thread needs it. Shuffle frames rather than
items with :class:`FrameGroupedSampler` so that each JPEG is decoded once per epoch; with
``shuffle=True`` over items every item of a batch comes from another frame and costs a decode (and,
from a cold compressed chunk, a chunk decompression). ``collate(batch, unique_images=True)`` stores each
frame's image once per batch (``image`` (U, 3, H, W) plus ``image_index`` (B,)).

>>> import functools
>>> from vega_bench.torch import FrameGroupedSampler
>>> loader = DataLoader(ds, batch_size=32, sampler=FrameGroupedSampler(ds, seed=0),
...                     collate_fn=functools.partial(collate, unique_images=True))
"""

from __future__ import annotations

import collections
import itertools
import os
import weakref
from collections import OrderedDict
from collections import abc as _abc
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from . import MODALITIES, MODALITY_IDS, Bench

__all__ = ["FrameGroupedSampler", "VegaDataset", "collate"]

_MODALITY_NAMES = {v: k for k, v in MODALITY_IDS.items()}


def _default_threads() -> int:
    """Decoding threads: 1 inside a DataLoader worker (the workers are the parallelism), else up to 4."""
    if torch.utils.data.get_worker_info() is not None:
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(4, cpus))


# The read-ahead pipelines of this process (Rust worker threads). Before a fork, each is paused until no
# worker is building, so the child inherits no lock a worker held; the child makes its own pipelines.
_PIPELINES: "weakref.WeakSet[Any]" = weakref.WeakSet()


def _pause_pipelines() -> None:
    for p in list(_PIPELINES):
        p.pause()


def _resume_pipelines() -> None:
    for p in list(_PIPELINES):
        p.resume()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(before=_pause_pipelines, after_in_parent=_resume_pipelines)


class _FrameTuples:
    """The tuples of one frame as tensors (image once, items stacked); items are views into them."""

    __slots__ = ("frame_id", "width", "height", "image", "goal_index", "modality", "text", "box", "waypoint",
                 "goal_position", "trajectory", "trajectory_len", "uniform", "esdf", "frame_id_tensor", "_rows")

    def __init__(self, d: Dict[str, Any], image_dtype: torch.dtype) -> None:
        self.frame_id = int(d["frame_id"])
        self.width = int(d["width"])
        self.height = int(d["height"])
        image = torch.from_numpy(d["image"])
        self.image = image if image_dtype == torch.uint8 else image.to(image_dtype).div_(255.0)
        self.goal_index = torch.from_numpy(d["goal_index"])
        self.modality = torch.from_numpy(d["modality"])
        self.text: List[str] = d["text"]
        self.box = torch.from_numpy(d["box"])
        self.waypoint = torch.from_numpy(d["waypoint"])
        self.goal_position = torch.from_numpy(d["goal_position"])
        self.trajectory = torch.from_numpy(d["trajectory"])
        self.trajectory_len: np.ndarray = d["trajectory_len"]
        # Every item's trajectory has the padded length: items are plain views, batches plain gathers.
        self.uniform = bool(np.all(self.trajectory_len == self.trajectory.shape[1]))
        self.esdf = None if d["esdf"] is None else torch.from_numpy(d["esdf"])
        self.frame_id_tensor = torch.tensor(self.frame_id, dtype=torch.int64)
        self._rows: Optional[List[Tuple[Any, ...]]] = None

    def rows(self) -> List[Tuple[Any, ...]]:
        """Per item: (modality, modality name, text, box, waypoint, trajectory, goal position, goal index),
        the tensors views of the stacked ones (made once per frame, a few C calls, not one per item)."""
        if self._rows is None:
            names = [_MODALITY_NAMES[m] for m in self.modality.tolist()]
            if self.uniform:
                trajs: Sequence[torch.Tensor] = self.trajectory.unbind(0)
            else:
                trajs = [self.trajectory[k, :n] for k, n in enumerate(self.trajectory_len.tolist())]
            self._rows = list(zip(self.modality.unbind(0), names, self.text, self.box.unbind(0),
                                  self.waypoint.unbind(0), trajs, self.goal_position.unbind(0),
                                  self.goal_index.unbind(0)))
        return self._rows


class VegaDataset(torch.utils.data.Dataset):
    """The training tuples of a bench, one item per (frame, goal, modality).

    Args:
        path: A shard file or a directory of ``shard-*.mcap`` files.
        modalities: The goal modalities to include, a subset of ``("text", "box", "wp")``.
        image_size: ``None`` for the stored size, or ``(H, W)`` to resize (antialiased bilinear, in Rust,
            within 1-2 levels of Pillow's ``BILINEAR``); boxes are scaled to the resized image.
        traj_stride: Keep every ``traj_stride``-th point of the 100 Hz path (1: all 501 points; 5: 20 Hz).
        image_dtype: ``torch.uint8`` (0..255) or a floating dtype (scaled to 0..1).
        frame_ids: Only these frames (default: all accepted frames).
        include_esdf: Also return the frame's ESDF as ``esdf`` ((nx, ny) float32, x-major).
        transform: A callable applied to each item dict before it is returned.
        cache_frames: How many frames' tuples each process keeps (items of one frame share them; a batch
            keeps all of its frames while it is built).
        decode_threads: Rust threads that read and decode the frames of one batch (or of a read-ahead);
            ``None``: 1 inside a DataLoader worker, else up to 4.
        read_ahead: How many frames are built ahead of use on sequential access (item ``i`` then the
            items after it, or a batch then the batch after it) or of a :class:`FrameGroupedSampler`'s
            announced frames; 0 disables it. With ``background``, the pipeline's window; without, the
            frames decoded in the same call as the ones asked for (7 gives each call 8 frames or more:
            with 2 threads, 1 frame per call left one thread idle half of the time).
        background: Build the frames expected next on persistent Rust worker threads while Python
            consumes the current ones (outside DataLoader workers only; ``decode_threads`` workers, at
            most ``read_ahead`` frames ahead): after each frame it had to read, the dataset schedules the
            ``read_ahead`` frames after it in order, or the next ones a :class:`FrameGroupedSampler`
            driving it will yield, and takes them as it reaches them (a frame no worker has started is
            built at once by the caller, so random access costs what it costs without it). Each worker
            also decompresses the chunk of the last frame scheduled ahead, so no thread waits at a chunk
            boundary. ``False``: the synchronous read-ahead (a request decodes the ``read_ahead`` frames
            after it in the same call), what DataLoader workers use. The items are the same either way.
        chunk_cache_mb: Decompressed MCAP chunks (4 MiB each, about 12 frames) each process keeps across
            the shards, least recently used dropped first. A shuffled epoch whose frames fall in chunks
            still cached decompresses nothing again; the default, 64 MiB, holds about 200 frames' chunks
            (a shard of 50 frames takes ~16 MiB). Per DataLoader worker.

    Each item is a dict:
        - ``image``: (3, H, W) image tensor (``image_dtype``). The images of one frame's items share
          memory with the dataset's frame cache: clone before modifying one in place.
        - ``modality``: int64 modality id (0 text, 1 box, 2 wp); ``modality_name``: the name.
        - ``text``: the goal's label for text items, else ``""``.
        - ``box``: (4,) float32 ``(x1, y1, x2, y2)`` in pixels of ``image`` for box items, else zeros.
        - ``waypoint``: (2,) float32 goal ``(x, y)`` in metres (robot frame) for wp items, else zeros.
        - ``trajectory``: (T, 2) float32 supervision path ``y_j`` (robot frame, start first).
        - ``goal_position``: (2,) float32 goal waypoint whatever the modality (a target for evaluation or
          auxiliary losses, not a policy input for text/box items).
        - ``frame_id``, ``goal_index``: int64.
        - ``esdf`` when ``include_esdf``.

    The tensors of an item are views into its frame's tuples (see :meth:`frame_tuples`).
    """

    def __init__(
        self,
        path: Union[str, "os.PathLike[str]"],
        modalities: Sequence[str] = MODALITIES,
        image_size: Optional[Tuple[int, int]] = None,
        traj_stride: int = 1,
        image_dtype: torch.dtype = torch.uint8,
        frame_ids: Optional[Sequence[int]] = None,
        include_esdf: bool = False,
        transform: Optional[Callable[[Dict[str, Any]], Any]] = None,
        cache_frames: int = 4,
        decode_threads: Optional[int] = None,
        read_ahead: int = 7,
        chunk_cache_mb: float = 64.0,
        background: bool = True,
    ) -> None:
        mods = tuple("wp" if m == "waypoint" else m for m in modalities)
        for m in mods:
            if m not in MODALITY_IDS:
                raise ValueError(f"unknown modality {m!r} (expected a subset of {MODALITIES})")
        if not mods:
            raise ValueError("modalities is empty")
        if int(traj_stride) < 1:
            raise ValueError(f"traj_stride must be >= 1, got {traj_stride}")
        if image_size is not None:
            image_size = (int(image_size[0]), int(image_size[1]))
            if image_size[0] < 1 or image_size[1] < 1:
                raise ValueError(f"image_size must be (H, W) with H, W >= 1, got {image_size}")
        if not (image_dtype == torch.uint8 or image_dtype.is_floating_point):
            raise ValueError(f"image_dtype must be torch.uint8 or a floating dtype, got {image_dtype}")
        if decode_threads is not None and int(decode_threads) < 1:
            raise ValueError(f"decode_threads must be >= 1, got {decode_threads}")
        if int(read_ahead) < 0:
            raise ValueError(f"read_ahead must be >= 0, got {read_ahead}")
        if not float(chunk_cache_mb) >= 0:
            raise ValueError(f"chunk_cache_mb must be >= 0, got {chunk_cache_mb}")
        self.path = os.fspath(path)
        self.modalities = mods
        self.image_size = image_size
        self.traj_stride = int(traj_stride)
        self.image_dtype = image_dtype
        self.include_esdf = bool(include_esdf)
        self.transform = transform
        self.cache_frames = max(1, int(cache_frames))
        self.decode_threads = None if decode_threads is None else int(decode_threads)
        self.read_ahead = int(read_ahead)
        self.chunk_cache_mb = float(chunk_cache_mb)
        self.background = bool(background)

        bench = Bench(self.path)
        fids, gis, mids = bench._native.items(list(mods))
        if frame_ids is not None:
            keep = np.isin(fids, np.asarray(list(frame_ids), dtype=np.uint64))
            fids, gis, mids = fids[keep], gis[keep], mids[keep]
        self._frame_ids = fids
        self._goal_indices = gis
        self._modality_ids = mids
        # Items are grouped by frame (ascending id): frame f's items are [_starts[f], _starts[f + 1]).
        self._frames, self._starts = np.unique(fids, return_index=True)
        self._starts = np.append(self._starts, len(fids)).astype(np.int64)
        self._frame_pos = np.repeat(np.arange(len(self._frames)), np.diff(self._starts))
        self._bench: Optional[Bench] = None
        self._pid = os.getpid()
        self._reset_state()
        self._bench = self._configure(bench)

    def _reset_state(self) -> None:
        """Per-process state: the frame cache, the background read-ahead and the access pattern."""
        self._cache: "OrderedDict[int, _FrameTuples]" = OrderedDict()
        # Frames the synchronous read-ahead decoded ahead of use (frame id -> tuples).
        self._ahead: "OrderedDict[int, _FrameTuples]" = OrderedDict()
        # The background read-ahead pipeline (made on first use in this process).
        self._pipeline: Any = None
        # Positions a FrameGroupedSampler announced as the next ones it yields.
        self._upcoming: List[int] = []
        self._last_pos = -1

    def _configure(self, bench: Bench) -> Bench:
        bench._native.chunk_cache_bytes = int(self.chunk_cache_mb * (1 << 20))
        return bench

    def __len__(self) -> int:
        return int(self._frame_ids.shape[0])

    @property
    def n_frames(self) -> int:
        """Number of distinct frames the items come from."""
        return int(self._frames.shape[0])

    @property
    def frame_ids(self) -> Tuple[int, ...]:
        """The frames the items come from, ascending."""
        return tuple(int(f) for f in self._frames)

    @property
    def frames_per_chunk(self) -> int:
        """About how many frames a compressed chunk of the shards holds (the ``block_frames`` of
        :class:`FrameGroupedSampler` that reads each chunk about once per epoch)."""
        shards = self._open().shards
        frames = sum(s["n_frames"] + s["n_rejects"] for s in shards)
        chunks = sum(s["n_chunks"] for s in shards)
        return max(1, round(frames / max(1, chunks)))

    def frame_items(self, frame_id: int) -> range:
        """The item indices of frame ``frame_id`` (consecutive; empty when the dataset has no such frame)."""
        p = int(np.searchsorted(self._frames, frame_id))
        if p >= len(self._frames) or int(self._frames[p]) != frame_id:
            return range(0)
        return range(int(self._starts[p]), int(self._starts[p + 1]))

    def item_key(self, index: int) -> Tuple[int, int, str]:
        """``(frame_id, goal_index, modality)`` of item ``index`` (no reading)."""
        return (int(self._frame_ids[index]), int(self._goal_indices[index]),
                _MODALITY_NAMES[int(self._modality_ids[index])])

    # -- per-process state: never pickled, reopened lazily after fork or in a spawned worker ----------
    def __getstate__(self) -> Dict[str, Any]:
        state = self.__dict__.copy()
        state["_bench"] = None
        state.update(_cache=OrderedDict(), _ahead=OrderedDict(), _pipeline=None, _upcoming=[], _last_pos=-1)
        return state

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._reset_state()

    def _open(self) -> Bench:
        if self._bench is None or self._pid != os.getpid():
            self._bench = self._configure(Bench(self.path))
            self._pid = os.getpid()
            self._reset_state()
        return self._bench

    def _native_args(self) -> Tuple[Any, ...]:
        threads = self.decode_threads if self.decode_threads is not None else _default_threads()
        return (list(self.modalities), self.image_size, self.traj_stride, self.include_esdf, threads)

    def _wrap(self, fid: int, d: Optional[Dict[str, Any]]) -> _FrameTuples:
        if d is None:
            raise KeyError(f"{self.path} has no accepted frame {fid}")
        t = _FrameTuples(d, self.image_dtype)
        # The item list was made from the same records: a mismatch means the files changed.
        p = int(np.searchsorted(self._frames, fid))
        lo, hi = int(self._starts[p]), int(self._starts[p + 1])
        if not (np.array_equal(t.goal_index.numpy(), self._goal_indices[lo:hi])
                and np.array_equal(t.modality.numpy(), self._modality_ids[lo:hi])):
            raise RuntimeError(f"{self.path}: frame {fid} no longer has the goals it had when the "
                               "dataset was made (were the shards rewritten?)")
        return t

    def _pipe(self) -> Any:
        """This process's read-ahead pipeline with ``background`` (outside DataLoader workers), else None."""
        if not self.background or self.read_ahead <= 0 or torch.utils.data.get_worker_info() is not None:
            return None
        if self._pipeline is None:
            mods, size, stride, esdf, threads = self._native_args()
            self._pipeline = self._open()._native.pipeline(mods, size, stride, esdf, threads, self.read_ahead)
            _PIPELINES.add(self._pipeline)
        return self._pipeline

    def _tuples(self, positions: Sequence[int]) -> List[_FrameTuples]:
        """The tuples of the frames at ``positions`` (indices into :attr:`frame_ids`): cached ones from
        memory, the others from the background pipeline (built ahead, or built now) or, without
        ``background``, decoded together in one Rust call on ``decode_threads`` threads (with the
        ``read_ahead`` frames after them on sequential access); then the pipeline is told which frames
        come next."""
        bench = self._open()
        wanted = [int(self._frames[p]) for p in positions]
        missing = [f for f in dict.fromkeys(wanted) if f not in self._cache]
        pipe = self._pipe()
        if pipe is not None:
            if missing:
                for fid, d in zip(missing, pipe.take(missing)):
                    self._cache[fid] = self._wrap(fid, d)
        else:
            for f in [f for f in missing if f in self._ahead]:
                self._cache[f] = self._ahead.pop(f)
            missing_now = [f for f in missing if f not in self._cache]
            extra: List[int] = []
            if missing_now and len(positions) > 1 and self.read_ahead > 0 \
                    and min(positions) <= self._last_pos + 1 <= max(positions) + 1:
                # A batch following the last one: decode the frames after it in the same call (kept in the
                # read-ahead store, moved to the cache when asked for).
                hi = max(positions)
                cand = range(hi + 1, min(hi + 1 + self.read_ahead, len(self._frames)))
                extra = [f for f in (int(self._frames[p]) for p in cand)
                         if f not in self._cache and f not in self._ahead]
            if missing_now:
                got = bench._native.frame_tuples(missing_now + extra, *self._native_args())
                for fid, d in zip(missing_now, got):
                    self._cache[fid] = self._wrap(fid, d)
                for fid, d in zip(extra, got[len(missing_now):]):
                    if d is not None:
                        self._ahead[fid] = self._wrap(fid, d)
                while len(self._ahead) > max(4 * self.read_ahead, 64):
                    self._ahead.popitem(last=False)
        out = []
        for f in wanted:
            self._cache.move_to_end(f)
            out.append(self._cache[f])
        keep = max(self.cache_frames, len(set(wanted)))
        while len(self._cache) > keep:
            self._cache.popitem(last=False)
        self._read_ahead(positions, n_new=len(missing), pipe=pipe)
        return out

    def _read_ahead(self, positions: Sequence[int], n_new: int, pipe: Any) -> None:
        """Notes the access pattern; with the pipeline, tells it the frames expected next: those a
        :class:`FrameGroupedSampler` announced, else the ``read_ahead`` frames (at least as many as this
        request needed) after these on sequential access, else none."""
        lo, hi = min(positions), max(positions)
        sequential = lo <= self._last_pos + 1 <= hi + 1 and hi >= self._last_pos
        self._last_pos = max(hi, self._last_pos) if sequential else hi
        upcoming, self._upcoming = self._upcoming, []
        if pipe is None or not (n_new or upcoming):
            return
        n = max(self.read_ahead, n_new)
        cand: Sequence[int] = ()
        if upcoming:
            cand = upcoming
        elif sequential:
            cand = range(self._last_pos + 1, min(self._last_pos + 1 + n, len(self._frames)))
        ids = [int(self._frames[p]) for p in cand]
        pipe.schedule([f for f in ids if f not in self._cache][:n])

    def _announce(self, upcoming: Sequence[int]) -> None:
        """Called by :class:`FrameGroupedSampler` (in this process) with the positions of the frames it
        yields after the current one: the read-ahead decodes those."""
        self._upcoming = list(upcoming)

    def frame_tuples(self, frame_id: int) -> Dict[str, Any]:
        """All items of frame ``frame_id`` at once, batched: ``image`` (3, H, W) once, and for its K items
        ``modality`` (K,), ``modality_name`` and ``text`` (lists of K strings), ``box`` (K, 4),
        ``waypoint`` (K, 2), ``goal_position`` (K, 2), ``trajectory`` (K, T, 2) (padded with the last
        point where lengths differ; ``trajectory_mask`` (K, T)), ``goal_index`` (K,), ``frame_id``
        (int), ``esdf`` when asked for. Row k is item ``frame_items(frame_id)[k]``. The tensors are the
        dataset's cached ones: clone before modifying them in place."""
        items = self.frame_items(frame_id)
        if not items:
            raise KeyError(f"the dataset has no frame {frame_id}")
        t = self._tuples([int(self._frame_pos[items.start])])[0]
        k = len(items)
        lens = torch.from_numpy(t.trajectory_len)
        out: Dict[str, Any] = {
            "image": t.image,
            "modality": t.modality,
            "modality_name": [_MODALITY_NAMES[int(m)] for m in t.modality.tolist()],
            "text": list(t.text),
            "box": t.box,
            "waypoint": t.waypoint,
            "trajectory": t.trajectory,
            "trajectory_mask": torch.arange(t.trajectory.shape[1]).unsqueeze(0) < lens.unsqueeze(1),
            "goal_position": t.goal_position,
            "frame_id": t.frame_id,
            "goal_index": t.goal_index,
        }
        assert out["modality"].shape[0] == k
        if self.include_esdf:
            out["esdf"] = t.esdf
        return out

    def _item(self, t: _FrameTuples, k: int) -> Dict[str, Any]:
        """Item ``k`` of a frame's tuples (views, no copies)."""
        modality, name, text, box, waypoint, trajectory, goal_position, goal_index = t.rows()[k]
        item: Dict[str, Any] = {
            "image": t.image,
            "modality": modality,
            "modality_name": name,
            "text": text,
            "box": box,
            "waypoint": waypoint,
            "trajectory": trajectory,
            "goal_position": goal_position,
            "frame_id": t.frame_id_tensor,
            "goal_index": goal_index,
        }
        if self.include_esdf:
            item["esdf"] = t.esdf
        return item

    def _check_index(self, index: int) -> int:
        n = len(self)
        i = int(index)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"item {index} out of range for a dataset of {n} items")
        return i

    def __getitem__(self, index: int) -> Any:
        index = self._check_index(index)
        pos = int(self._frame_pos[index])
        fid = int(self._frames[pos])
        if fid in self._cache:
            t = self._cache[fid]
            self._cache.move_to_end(fid)
        else:
            # Sequential access (this frame follows the last one read): decode the next frames with it
            # (unless the pipeline builds them in the background).
            ahead = self.read_ahead if pos == self._last_pos + 1 and self._pipe() is None else 0
            t = self._tuples(list(range(pos, min(pos + 1 + ahead, len(self._frames)))))[0]
        item = self._item(t, index - int(self._starts[pos]))
        return self.transform(item) if self.transform is not None else item

    def __getitems__(self, indices: Sequence[int]) -> Any:
        """A whole batch at once (``DataLoader`` calls this with the batch's indices): the batch's frames
        are decoded together (in parallel), and the batch is gathered from their tuples. Returns a
        sequence of the items that :func:`collate` turns into the batch without rebuilding it (any other
        ``collate_fn`` gets the items one by one). With a ``transform``, the items are built one by one."""
        idx = [self._check_index(i) for i in indices]
        if self.transform is not None or not idx:
            return [self[i] for i in idx]
        ia = np.asarray(idx, dtype=np.int64)
        pos = self._frame_pos[ia]
        uniq, inv = np.unique(pos, return_inverse=True)
        frames = self._tuples([int(p) for p in uniq])
        if not all(t.uniform for t in frames) or len({t.trajectory.shape[1] for t in frames}) != 1 \
                or len({tuple(t.image.shape) for t in frames}) != 1:
            return [self[i] for i in idx]
        # Rows of the frames' stacked arrays, concatenated in `uniq` order.
        offsets = np.concatenate([[0], np.cumsum([t.modality.shape[0] for t in frames])])
        rows = offsets[inv] + (ia - self._starts[pos])
        return _Batch(self, idx, frames, inv, rows)

    def __repr__(self) -> str:
        return (f"VegaDataset({self.path!r}, {len(self)} items, modalities={self.modalities}, "
                f"image_size={self.image_size}, traj_stride={self.traj_stride})")


class _Batch(_abc.Sequence):  # type: ignore[type-arg]
    """What :meth:`VegaDataset.__getitems__` returns: the batch's frames' tuples and where each item sits
    in them. :func:`collate` gathers the batch from them directly; any other ``collate_fn`` sees a sequence
    of the items themselves (built when asked for)."""

    def __init__(self, dataset: VegaDataset, indices: List[int], frames: List[_FrameTuples], inv: np.ndarray,
                 rows: np.ndarray) -> None:
        self._dataset = dataset
        self._indices = indices
        self._frames = frames
        self._inv = inv
        self._rows = rows

    def __len__(self) -> int:
        return len(self._indices)

    def __getitem__(self, j: Any) -> Any:
        if isinstance(j, slice):
            return [self._dataset[i] for i in self._indices[j]]
        return self._dataset[self._indices[j]]

    def collate(self, unique_images: bool) -> Dict[str, Any]:
        frames, inv_l = self._frames, self._inv.tolist()
        rows = torch.from_numpy(self._rows)

        def gather(name: str) -> torch.Tensor:
            parts = [getattr(t, name) for t in frames]
            return (parts[0] if len(parts) == 1 else torch.cat(parts)).index_select(0, rows)

        offsets = np.concatenate([[0], np.cumsum([t.modality.shape[0] for t in frames])])
        k_l = (self._rows - offsets[self._inv]).tolist()
        modality = gather("modality")
        out: Dict[str, Any] = {}
        if unique_images:
            out["image"] = torch.stack([t.image for t in frames])
            out["image_index"] = torch.from_numpy(self._inv.astype(np.int64))
        else:
            out["image"] = torch.stack([frames[j].image for j in inv_l])
        out["modality"] = modality
        out["modality_name"] = [_MODALITY_NAMES[m] for m in modality.tolist()]
        out["text"] = [frames[j].text[k] for j, k in zip(inv_l, k_l)]
        out["box"] = gather("box")
        out["waypoint"] = gather("waypoint")
        out["trajectory"] = gather("trajectory")
        out["goal_position"] = gather("goal_position")
        out["frame_id"] = torch.tensor([frames[j].frame_id for j in inv_l], dtype=torch.int64)
        out["goal_index"] = gather("goal_index")
        if self._dataset.include_esdf:
            out["esdf"] = (torch.stack([t.esdf for t in frames]) if unique_images
                           else torch.stack([frames[j].esdf for j in inv_l]))
        out["trajectory_mask"] = torch.ones(out["trajectory"].shape[:2], dtype=torch.bool)
        return out


class FrameGroupedSampler(torch.utils.data.Sampler):  # type: ignore[type-arg]
    """Shuffles frames, not items: yields every item index of :class:`VegaDataset` once per epoch, the
    items of each frame together (in a shuffled order within the frame when ``shuffle``), the frames in a
    seeded random order. Each frame's JPEG is then decoded once per epoch (a frame has about 20
    (goal, modality) items), where ``shuffle=True`` over items decodes one per item.

    Args:
        dataset: The dataset (only its frame grouping is used).
        shuffle: ``False`` yields the dataset's own order.
        seed: The permutation's seed; epoch ``e`` uses ``seed + e`` (see :meth:`set_epoch`), so runs are
            reproducible and every epoch differs.
        block_frames: Shuffle runs of this many consecutive frames (the runs in random order, the frames
            of a run in random order) instead of single frames. A shard stores several frames per
            compressed chunk, and reading a frame whose chunk fell out of the dataset's chunk cache
            (``chunk_cache_mb``) decompresses that chunk again; ``block_frames=dataset.frames_per_chunk``
            reads each chunk about once per epoch whatever the cache (several times faster from a cold
            chunk), at the price of frames of a run meeting in neighbouring batches. 1 (the default):
            every frame on its own.

    Batches hold few frames each (the trade-off: items of a batch are correlated through their frame).
    Works with any number of DataLoader workers (the sampler runs in the main process). Without workers
    it tells the dataset which frames come next (drawn :attr:`LOOKAHEAD` frames ahead; the order is the
    same), which the dataset's read-ahead pipeline (``background``, the default) builds ahead.
    """

    def __init__(self, dataset: VegaDataset, shuffle: bool = True, seed: int = 0, block_frames: int = 1) -> None:
        if int(block_frames) < 1:
            raise ValueError(f"block_frames must be >= 1, got {block_frames}")
        self._starts = dataset._starts
        self._dataset = dataset
        self.shuffle = bool(shuffle)
        self.seed = int(seed)
        self.block_frames = int(block_frames)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Selects the permutation of epoch ``epoch`` (call before iterating each epoch)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return int(self._starts[-1])

    #: Frames the sampler draws ahead of the one it yields and announces to the dataset (its read-ahead).
    LOOKAHEAD = 8

    def _frames(self, g: torch.Generator) -> Iterator[Tuple[int, List[int]]]:
        """(frame position, its items' order) in epoch order, drawing from ``g`` lazily."""
        n_frames = len(self._starts) - 1
        k = self.block_frames
        n_blocks = (n_frames + k - 1) // k
        for blk in torch.randperm(n_blocks, generator=g).tolist():
            lo_f = blk * k
            for j in torch.randperm(min(k, n_frames - lo_f), generator=g).tolist():
                f = lo_f + j
                yield f, torch.randperm(int(self._starts[f + 1] - self._starts[f]), generator=g).tolist()

    def __iter__(self) -> Iterator[int]:
        if not self.shuffle:
            yield from range(len(self))
            return
        g = torch.Generator()
        g.manual_seed(self.seed + self.epoch)
        # Drawing a few frames ahead changes nothing in the order (the same draws, earlier), and lets the
        # dataset decode them in the background while the current batch is built.
        frames = self._frames(g)
        window = collections.deque(itertools.islice(frames, self.LOOKAHEAD + 1))
        while window:
            f, order = window.popleft()
            nxt = next(frames, None)
            if nxt is not None:
                window.append(nxt)
            self._dataset._announce([w[0] for w in window])
            lo = int(self._starts[f])
            for i in order:
                yield lo + i


def collate(batch: Sequence[Dict[str, Any]], unique_images: bool = False) -> Dict[str, Any]:
    """Batches :class:`VegaDataset` items: tensors are stacked, strings (``text``, ``modality_name``) kept
    as lists. What :meth:`VegaDataset.__getitems__` returns is gathered from its frames' tuples directly.

    ``unique_images=True`` (``collate_fn=functools.partial(collate, unique_images=True)``) stores each
    frame's image once: ``image`` is (U, 3, H, W) for the U distinct frames of the batch (ascending
    frame id) and ``image_index`` (B,) int64 gives item b's image, ``image[image_index[b]]`` — a model can
    encode each image once, and far less memory is copied (a frame has about 20 items); ``esdf`` likewise. Trajectories of different lengths (shards with different horizons) are padded with their
    last point, and ``trajectory_mask`` (B, T) bool marks the real points."""
    if isinstance(batch, _Batch):
        return batch.collate(unique_images)
    if not batch:
        raise ValueError("collate() got an empty batch")
    if unique_images and "image" in batch[0] and "frame_id" in batch[0]:
        fids = [int(b["frame_id"]) for b in batch]
        first: Dict[int, int] = {}
        for i, f in enumerate(fids):
            first.setdefault(f, i)
        order = sorted(first)
        image_index = torch.tensor([order.index(f) for f in fids], dtype=torch.int64)
        keep = [first[f] for f in order]
        shared = {k: torch.stack([batch[i][k] for i in keep]) for k in ("image", "esdf") if k in batch[0]}
        rest = collate([{k: v for k, v in b.items() if k not in shared} for b in batch])
        out_u: Dict[str, Any] = {"image": shared["image"], "image_index": image_index}
        out_u.update(rest)
        if "esdf" in shared:
            out_u["esdf"] = shared["esdf"]
        return out_u
    out: Dict[str, Any] = {}
    for key in batch[0]:
        values = [b[key] for b in batch]
        first = values[0]
        if isinstance(first, torch.Tensor):
            shapes = {tuple(v.shape) for v in values}
            if len(shapes) == 1:
                out[key] = torch.stack(values)
            elif key == "trajectory":
                t_max = max(v.shape[0] for v in values)
                padded = torch.empty((len(values), t_max, 2), dtype=first.dtype)
                mask = torch.zeros((len(values), t_max), dtype=torch.bool)
                for i, v in enumerate(values):
                    padded[i, : v.shape[0]] = v
                    padded[i, v.shape[0]:] = v[-1]
                    mask[i, : v.shape[0]] = True
                out[key] = padded
                out["trajectory_mask"] = mask
            else:
                raise ValueError(f"collate(): items disagree on the shape of {key!r}: {sorted(shapes)} "
                                 "(give the dataset an image_size)")
        elif isinstance(first, (str, bytes)) or first is None:
            out[key] = values
        elif isinstance(first, (bool, int, float)):
            out[key] = torch.tensor(values)
        else:
            out[key] = values
    if "trajectory" in out and "trajectory_mask" not in out:
        t = out["trajectory"]
        out["trajectory_mask"] = torch.ones(t.shape[:2], dtype=torch.bool)
    return out
