"""Type stubs of the native extension ``vega_bench._vega_bench`` (Rust, pyo3). Use the wrappers in
:mod:`vega_bench`; this module's API may change between versions."""

from os import PathLike
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str
FORMAT_VERSION: int

_Path = Union[str, "PathLike[str]"]
_Prediction = Tuple[int, int, str, npt.NDArray[np.float64]]

class VegaError(OSError):
    """A shard could not be opened or read; ``path`` and ``reason`` hold the file and the reason."""

    path: Optional[str]
    reason: str

class _Bench:
    """An open bench (``vega_shard::Bench``): one shard or a directory of shards. Not picklable."""

    def __init__(self, path: _Path) -> None: ...
    @property
    def path(self) -> str: ...
    def frame_ids(self) -> List[int]: ...
    def __len__(self) -> int: ...
    def contains(self, frame_id: int) -> bool: ...
    def read_frame(
        self,
        frame_id: int,
        image: str = "rgb",
        image_size: Optional[Tuple[int, int]] = None,
        grids: bool = True,
        chw: bool = False,
    ) -> Optional[Dict[str, Any]]: ...
    def items(
        self, modalities: List[str]
    ) -> Tuple[npt.NDArray[np.uint64], npt.NDArray[np.uint32], npt.NDArray[np.uint8]]: ...
    def frame_tuples(
        self,
        frame_ids: List[int],
        modalities: List[str],
        image_size: Optional[Tuple[int, int]] = None,
        traj_stride: int = 1,
        esdf: bool = False,
        threads: int = 1,
        image: bool = True,
    ) -> List[Optional[Dict[str, Any]]]:
        """The training tuples of whole frames (one dict per id, ``None`` for a frame the bench lacks):
        ``image`` (3, H, W) uint8 and, for the frame's K items, ``goal_index``, ``modality`` (K,) int64,
        ``text`` (K strings), ``box`` (K, 4), ``waypoint``, ``goal_position`` (K, 2) float32,
        ``trajectory`` (K, T, 2) float32 (padded with the last point), ``trajectory_len`` (K,) int64,
        ``esdf``, ``frame_id``, ``width``, ``height``. Read and decoded on ``threads`` threads without the
        GIL."""
        ...
    def pipeline(
        self,
        modalities: List[str],
        image_size: Optional[Tuple[int, int]] = None,
        traj_stride: int = 1,
        esdf: bool = False,
        threads: int = 2,
        window: int = 8,
    ) -> _Pipeline:
        """A read-ahead pipeline: ``threads`` worker threads build the ``frame_tuples`` of the frames
        scheduled next, at most ``window`` ahead."""
        ...
    chunk_cache_bytes: int
    """Byte budget of decompressed MCAP chunks kept across the shards (default 64 MiB)."""
    def read_stats(self) -> Dict[str, int]:
        """``chunks_decompressed``, ``chunk_cache_hits``, ``bytes_read``, ``cached_bytes`` (all shards)."""
        ...
    def shards(self) -> List[Dict[str, Any]]: ...
    def rejects(self) -> List[Dict[str, Any]]: ...
    def verify(self) -> None: ...
    def baseline(self, kind: str, speed: float = 1.0, dt: float = 0.01, horizon: float = 5.0) -> List[_Prediction]: ...

class _Pipeline:
    """Worker threads building the tuples of the frames scheduled next (see ``_Bench.pipeline``)."""

    threads: int
    def schedule(self, frame_ids: List[int]) -> None:
        """The frames expected next, in order (replaces the plan; built frames not listed are dropped)."""
        ...
    def take(self, frame_ids: List[int]) -> List[Optional[Dict[str, Any]]]:
        """``frame_tuples(frame_ids)``: built ones at once, others waited for or built now (without the
        GIL); raises the first failing frame's error."""
        ...
    def pause(self) -> None:
        """Waits until no worker is building and keeps them idle until ``resume()`` (before a fork)."""
        ...
    def resume(self) -> None: ...
    def stats(self) -> Dict[str, int]:
        """``built_ahead``, ``taken_ready``, ``waited``, ``built_by_caller``, ``discarded``, ``ready``."""
        ...

def evaluate(
    bench: _Bench,
    frame_ids: List[int],
    goal_indices: List[int],
    modalities: List[str],
    points: List[npt.NDArray[np.float64]],
) -> Tuple[str, str]: ...
def evaluate_jsonl(bench: _Bench, path: _Path) -> Tuple[str, str]: ...
def read_predictions_jsonl(path: _Path) -> List[_Prediction]: ...
def esdf(
    classes: npt.NDArray[np.uint8], resolution: float, origin: Tuple[float, float] = (0.0, -5.0), policy: str = "paper"
) -> npt.NDArray[np.float32]: ...
def plan(
    esdf: npt.NDArray[np.float32],
    goal: Tuple[float, float],
    resolution: float = 0.05,
    origin: Tuple[float, float] = (0.0, -5.0),
    seed: int = 0,
    frame_id: int = 0,
    goal_index: int = 0,
    params: Optional[Dict[str, Any]] = None,
) -> Dict[str, Any]: ...
def mppi_defaults() -> Dict[str, Any]: ...
def straight_line(
    goal: Tuple[float, float], speed: float = 1.0, dt: float = 0.01, horizon: float = 5.0
) -> npt.NDArray[np.float64]: ...
