"""PyTorch access to VEGA-Bench: the paper's training tuples ``(I_t, g_j, m_j, y_j)`` as a map-style dataset.

>>> from torch.utils.data import DataLoader
>>> from vega_bench.torch import VegaDataset, collate
>>> ds = VegaDataset("out/", image_size=(240, 320), traj_stride=5)
>>> loader = DataLoader(ds, batch_size=32, num_workers=4, collate_fn=collate)
>>> batch = next(iter(loader))
>>> batch["image"].shape, batch["trajectory"].shape, batch["text"][:2]

One item per (frame, goal, modality), in frame id, goal index, modality order (text, box, wp). Each
process opens its own shard readers on first access (the Rust handles are never pickled), so the dataset
works with any number of DataLoader workers and either start method (fork or spawn). Items of the same
frame share one decoded image (a small per-process frame cache), so sequential or frame-grouped access
decodes each JPEG once.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from . import MODALITIES, MODALITY_IDS, Bench, Frame

__all__ = ["VegaDataset", "collate"]

_MODALITY_NAMES = {v: k for k, v in MODALITY_IDS.items()}


class VegaDataset(torch.utils.data.Dataset):
    """The training tuples of a bench, one item per (frame, goal, modality).

    Args:
        path: A shard file or a directory of ``shard-*.mcap`` files.
        modalities: The goal modalities to include, a subset of ``("text", "box", "wp")``.
        image_size: ``None`` for the stored size, or ``(H, W)`` to resize (bilinear, antialiased, done in
            Rust); boxes are scaled to the resized image.
        traj_stride: Keep every ``traj_stride``-th point of the 100 Hz path (1: all 501 points; 5: 20 Hz).
        image_dtype: ``torch.uint8`` (0..255) or a floating dtype (scaled to 0..1).
        frame_ids: Only these frames (default: all accepted frames).
        include_esdf: Also return the frame's ESDF as ``esdf`` ((nx, ny) float32, x-major).
        transform: A callable applied to each item dict before it is returned.
        cache_frames: How many decoded frames each process keeps (items of one frame share them).

    Each item is a dict:
        - ``image``: (3, H, W) image tensor (``image_dtype``). uint8 images of one frame's items share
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
        cache_frames: int = 2,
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
        self.path = os.fspath(path)
        self.modalities = mods
        self.image_size = image_size
        self.traj_stride = int(traj_stride)
        self.image_dtype = image_dtype
        self.include_esdf = bool(include_esdf)
        self.transform = transform
        self.cache_frames = max(1, int(cache_frames))

        bench = Bench(self.path)
        fids, gis, mids = bench._native.items(list(mods))
        if frame_ids is not None:
            keep = np.isin(fids, np.asarray(list(frame_ids), dtype=np.uint64))
            fids, gis, mids = fids[keep], gis[keep], mids[keep]
        self._frame_ids = fids
        self._goal_indices = gis
        self._modality_ids = mids
        self._bench: Optional[Bench] = bench
        self._pid = os.getpid()
        self._cache: "OrderedDict[int, Frame]" = OrderedDict()

    def __len__(self) -> int:
        return int(self._frame_ids.shape[0])

    @property
    def n_frames(self) -> int:
        """Number of distinct frames the items come from."""
        return int(np.unique(self._frame_ids).shape[0])

    def item_key(self, index: int) -> Tuple[int, int, str]:
        """``(frame_id, goal_index, modality)`` of item ``index`` (no reading)."""
        return (int(self._frame_ids[index]), int(self._goal_indices[index]),
                _MODALITY_NAMES[int(self._modality_ids[index])])

    # -- per-process state: never pickled, reopened lazily after fork or in a spawned worker ----------
    def __getstate__(self) -> Dict[str, Any]:
        state = self.__dict__.copy()
        state["_bench"] = None
        state["_cache"] = OrderedDict()
        return state

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self.__dict__.update(state)

    def _open(self) -> Bench:
        if self._bench is None or self._pid != os.getpid():
            self._bench = Bench(self.path)
            self._pid = os.getpid()
            self._cache = OrderedDict()
        return self._bench

    def _frame(self, frame_id: int) -> Tuple[Frame, torch.Tensor]:
        """The frame and its (3, H, W) uint8 image (resized), decoded once per process and cached."""
        bench = self._open()
        hit = self._cache.get(frame_id)
        if hit is not None:
            self._cache.move_to_end(frame_id)
            return hit
        # Planar (3, H, W) straight from Rust: a torch permute + copy of an interleaved uint8 image is slow.
        d = bench._native.read_frame(frame_id, "rgb", None, self.include_esdf, True)
        if d is None:
            raise KeyError(f"{self.path} has no accepted frame {frame_id}")
        image = torch.from_numpy(d["rgb"])
        d["rgb"] = None
        if self.image_size is not None and tuple(image.shape[1:]) != self.image_size:
            image = _resize(image, self.image_size)
        hit = (Frame._from_dict(d), image)
        self._cache[frame_id] = hit
        while len(self._cache) > self.cache_frames:
            self._cache.popitem(last=False)
        return hit

    def __getitem__(self, index: int) -> Any:
        n = len(self)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"item {index} out of range for a dataset of {n} items")
        frame_id, goal_index, modality = self.item_key(index)
        f, planar = self._frame(frame_id)
        goal = f.goal(goal_index)
        traj = goal.trajectory
        assert traj is not None

        # uint8 items of one frame share the cached image tensor (no per-item copy; `collate` stacks them
        # into a new batch tensor). Clone it before modifying an item's image in place.
        if self.image_dtype == torch.uint8:
            image = planar
        else:
            image = planar.to(self.image_dtype).div_(255.0)

        box = torch.zeros(4, dtype=torch.float32)
        if modality == "box" and goal.box is not None:
            sy = planar.shape[1] / f.height
            sx = planar.shape[2] / f.width
            x1, y1, x2, y2 = goal.box
            box = torch.tensor([x1 * sx, y1 * sy, x2 * sx, y2 * sy], dtype=torch.float32)
        waypoint = torch.zeros(2, dtype=torch.float32)
        if modality == "wp":
            waypoint = torch.tensor(goal.waypoint, dtype=torch.float32)
        path = traj.path[:: self.traj_stride]
        item: Dict[str, Any] = {
            "image": image,
            "modality": torch.tensor(MODALITY_IDS[modality], dtype=torch.int64),
            "modality_name": modality,
            "text": (goal.label or "") if modality == "text" else "",
            "box": box,
            "waypoint": waypoint,
            "trajectory": torch.from_numpy(np.ascontiguousarray(path, dtype=np.float32)),
            "goal_position": torch.tensor(goal.waypoint, dtype=torch.float32),
            "frame_id": torch.tensor(frame_id, dtype=torch.int64),
            "goal_index": torch.tensor(goal_index, dtype=torch.int64),
        }
        if self.include_esdf:
            assert f.esdf is not None
            item["esdf"] = torch.from_numpy(f.esdf)
        return self.transform(item) if self.transform is not None else item

    def __repr__(self) -> str:
        return (f"VegaDataset({self.path!r}, {len(self)} items, modalities={self.modalities}, "
                f"image_size={self.image_size}, traj_stride={self.traj_stride})")


def _resize(image: torch.Tensor, size: Tuple[int, int]) -> torch.Tensor:
    """Bilinear, antialiased resize of a (3, H, W) uint8 image (torch's vectorised uint8 path)."""
    x = image.unsqueeze(0)
    try:
        y = torch.nn.functional.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
    except RuntimeError:  # older torch: no uint8 kernel
        y = torch.nn.functional.interpolate(x.float(), size=size, mode="bilinear", antialias=True,
                                            align_corners=False).round_().clamp_(0, 255).to(torch.uint8)
    return y[0].contiguous()


def collate(batch: List[Dict[str, Any]]) -> Dict[str, Any]:
    """Batches :class:`VegaDataset` items: tensors are stacked, strings (``text``, ``modality_name``) kept
    as lists. Trajectories of different lengths (shards with different horizons) are padded with their
    last point, and ``trajectory_mask`` (B, T) bool marks the real points."""
    if not batch:
        raise ValueError("collate() got an empty batch")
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
