"""VEGA-Bench for Python.

Read the MCAP shards that ``vega generate`` writes, score a policy's trajectories exactly as
``vega eval`` does, train on the paper's tuples with :mod:`vega_bench.torch`, draw frames with
:mod:`vega_bench.plot`, and call the ESDF and MPPI kernels directly.

>>> import vega_bench
>>> bench = vega_bench.open("out/")                 # one shard-*.mcap or a directory of them
>>> frame = bench[bench.frame_ids[0]]                # random access by frame id (MCAP indexes)
>>> frame.rgb.shape, frame.esdf.shape                # (H, W, 3) uint8, (nx, ny) float32, x-major
>>> report = vega_bench.evaluate(bench, bench.baseline("straight"))
>>> print(vega_bench.format_table(report))

Everything heavy runs in Rust (the ``vega_bench._vega_bench`` extension, the same code as the ``vega``
CLI) with the GIL released; arrays are handed over without copies.

Conventions: metres, seconds, radians; robot frame x forward, y left, origin on the floor under the
camera. Grids are x-major: ``esdf[ix, iy]`` is the cell whose centre is
``(origin[0] + (ix + 0.5) * resolution, origin[1] + (iy + 0.5) * resolution)`` (``axis_order == "xy"``).
"""

from __future__ import annotations

import builtins
import json
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, Iterator, List, Mapping, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from . import _vega_bench as _native
from ._vega_bench import VegaError

__version__: str = _native.__version__

__all__ = [
    "Bench",
    "Counts",
    "Frame",
    "Goal",
    "Leveling",
    "MODALITIES",
    "MODALITY_IDS",
    "Plane",
    "Trajectory",
    "VegaError",
    "esdf",
    "evaluate",
    "format_table",
    "mppi_defaults",
    "open",
    "plan",
    "read_predictions",
    "straight_line",
    "to_dataframe",
    "write_predictions",
]

#: The goal modalities of VEGA-Bench, in the order the paper lists them.
MODALITIES: Tuple[str, str, str] = ("text", "box", "wp")
#: Integer id of each modality (the ``modality`` field of :class:`vega_bench.torch.VegaDataset` items).
MODALITY_IDS: Dict[str, int] = {"text": 0, "box": 1, "wp": 2}

PathLike = Union[str, "os.PathLike[str]"]
#: One prediction: ``(frame_id, goal_index, modality, points)`` with ``points`` an (N, 2) array.
Prediction = Tuple[int, int, str, np.ndarray]


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A trajectory toward one goal: the shard's MPPI reference, or the result of :func:`plan`.

    Attributes:
        goal_index: Index of the goal in its frame.
        path: (N, 2) float32 supervision path ``(x, y)`` at ``path_dt`` (100 Hz), start first; N = 501
            for the paper's 5 s horizon.
        poses: (H + 1, 3) float32 poses ``(x, y, theta)`` every ``dt``, start ``(0, 0, 0)`` first.
        controls: (H, 2) float32 controls ``(v, omega)`` (m/s, rad/s).
        cost: MPPI cost of the controls (float64 re-evaluation).
        reached: Some point is within the goal tolerance (0.5 m).
        collision_free: No point has negative clearance (robot radius included) or leaves the ESDF.
        min_clearance: Smallest ESDF value along the trajectory (metres).
        final_dist: Distance from the final pose to the goal (metres).
        closest_dist: Smallest distance from any pose to the goal (metres).
        dt: Control period (seconds, 0.05).
        path_dt: Period of ``path`` (seconds, 0.01).
    """

    goal_index: int
    path: np.ndarray = field(repr=False)
    poses: np.ndarray = field(repr=False)
    controls: np.ndarray = field(repr=False)
    cost: float
    reached: bool
    collision_free: bool
    min_clearance: float
    final_dist: float
    closest_dist: float
    dt: float
    path_dt: float

    @classmethod
    def _from_dict(cls, d: Mapping[str, Any], goal_index: Optional[int] = None) -> "Trajectory":
        return cls(
            goal_index=d["goal_index"] if goal_index is None else goal_index,
            path=d["path"],
            poses=d["poses"],
            controls=d["controls"],
            cost=d["cost"],
            reached=d["reached"],
            collision_free=d["collision_free"],
            min_clearance=d["min_clearance"],
            final_dist=d["final_dist"],
            closest_dist=d["closest_dist"],
            dt=d["dt"],
            path_dt=d["path_dt"],
        )


@dataclass(frozen=True, eq=False)
class Goal:
    """One goal of a frame.

    Attributes:
        index: Goal index in the frame (object goals first, then free-space samples).
        kind: ``"object"`` (a detection anchored on the floor) or ``"free_space"``.
        modalities: The modalities the goal is offered in, a subset of ``("text", "box", "wp")``.
        label: Detection label (object goals), else ``None``.
        box: Detection box ``(x1, y1, x2, y2)`` in pixels (object goals), else ``None``.
        waypoint: Goal position ``(x, y)`` in the robot frame (metres).
        trajectory: The shard's MPPI reference trajectory toward this goal.
    """

    index: int
    kind: str
    modalities: Tuple[str, ...]
    label: Optional[str]
    box: Optional[Tuple[float, float, float, float]]
    waypoint: Tuple[float, float]
    trajectory: Optional[Trajectory] = field(default=None, repr=False)


class Plane(NamedTuple):
    """The floor plane in the camera frame: ``normal . p + offset = 0``, normal toward the camera."""

    normal: Tuple[float, float, float]
    offset: float
    n_inliers: int
    inlier_ratio: float
    rms_residual: float


class Leveling(NamedTuple):
    """The camera → robot transform ``p_robot = rotation @ p_cam + translation`` and the camera pose."""

    rotation: np.ndarray
    translation: Tuple[float, float, float]
    camera_height: float
    pitch: float
    roll: float


class Counts(NamedTuple):
    """Cells of each visibility class in the BEV class grid."""

    free: int
    occupied: int
    unknown: int


@dataclass(frozen=True, eq=False)
class Frame:
    """One accepted frame of a bench: the image, the geometry, the goals and their trajectories.

    Attributes:
        frame_id: The frame's id (its position in the source).
        timestamp_ns: The source's timestamp (nanoseconds).
        width, height: Image size in pixels (of the stored image; ``rgb`` may be resized).
        intrinsics: Pinhole ``(fx, fy, cx, cy)`` in pixels.
        rgb: (H, W, 3) uint8 RGB decoded from the stored JPEG, or ``None`` when not decoded.
        esdf: (nx, ny) float32 signed ESDF in metres, x-major (``esdf[ix, iy]``), or ``None``.
        classes: (nx, ny) uint8 visibility classes (0 free, 1 occupied, 2 unknown), x-major, or ``None``.
        origin: Robot-frame ``(x, y)`` of the grids' lower corner (metres).
        resolution: Cell edge (metres).
        plane: The fitted floor plane (camera frame).
        leveling: Camera → robot transform and camera height, pitch, roll.
        n_valid: Valid points of the point map.
        counts: Cells per visibility class.
        detections: ``(label, (x1, y1, x2, y2))`` of every detection, in model order.
        goals: The goals, by index; each carries its ``trajectory``.
        trajectories: The MPPI reference trajectories, same order as ``goals``.
        dropped: Detections that did not become goals: dicts with ``label``, ``box``, ``code``,
            ``message``.
        jpeg: The stored JPEG bytes when read with ``image="jpeg"``, else ``None``.
    """

    frame_id: int
    timestamp_ns: int
    width: int
    height: int
    intrinsics: Tuple[float, float, float, float]
    rgb: Optional[np.ndarray]
    esdf: Optional[np.ndarray]
    classes: Optional[np.ndarray]
    origin: Tuple[float, float]
    resolution: float
    plane: Plane
    leveling: Leveling
    n_valid: int
    counts: Counts
    detections: List[Tuple[str, Tuple[float, float, float, float]]]
    goals: List[Goal]
    trajectories: List[Trajectory]
    dropped: List[Dict[str, Any]]
    jpeg: Optional[bytes] = None
    grid_shape: Tuple[int, int] = (0, 0)

    #: Layout of ``esdf`` and ``classes``: the first index is x (forward), the second y (left).
    axis_order = "xy"

    @property
    def camera_height(self) -> float:
        """Camera height above the floor (metres)."""
        return self.leveling.camera_height

    @property
    def pitch(self) -> float:
        """Camera pitch (radians, positive = looking down)."""
        return self.leveling.pitch

    @property
    def roll(self) -> float:
        """Camera roll about the optical axis (radians)."""
        return self.leveling.roll

    @property
    def extent(self) -> Tuple[float, float, float, float]:
        """The grids' domain ``(x_min, x_max, y_min, y_max)`` in metres."""
        nx, ny = self.grid_shape
        x0, y0 = self.origin
        return (x0, x0 + nx * self.resolution, y0, y0 + ny * self.resolution)

    def goal(self, index: int) -> Goal:
        """The goal with index ``index`` (``KeyError`` when the frame has none)."""
        for g in self.goals:
            if g.index == index:
                return g
        raise KeyError(f"frame {self.frame_id} has no goal {index}")

    def trajectory(self, goal_index: int) -> Trajectory:
        """The reference trajectory of goal ``goal_index``."""
        t = self.goal(goal_index).trajectory
        assert t is not None
        return t

    @classmethod
    def _from_dict(cls, d: Dict[str, Any]) -> "Frame":
        trajectories = [Trajectory._from_dict(t) for t in d["trajectories"]]
        by_index = {t.goal_index: t for t in trajectories}
        goals = [
            Goal(
                index=g["index"],
                kind=g["kind"],
                modalities=tuple(g["modalities"]),
                label=g["label"],
                box=g["box"],
                waypoint=g["waypoint"],
                trajectory=by_index.get(g["index"]),
            )
            for g in d["goals"]
        ]
        p, lv, c = d["plane"], d["leveling"], d["counts"]
        return cls(
            frame_id=d["frame_id"],
            timestamp_ns=d["timestamp_ns"],
            width=d["width"],
            height=d["height"],
            intrinsics=d["intrinsics"],
            rgb=d["rgb"],
            esdf=d["esdf"],
            classes=d["classes"],
            origin=d["origin"],
            resolution=d["resolution"],
            plane=Plane(p["normal"], p["offset"], p["n_inliers"], p["inlier_ratio"], p["rms_residual"]),
            leveling=Leveling(lv["rotation"], lv["translation"], lv["camera_height"], lv["pitch"], lv["roll"]),
            n_valid=d["n_valid"],
            counts=Counts(c["free"], c["occupied"], c["unknown"]),
            detections=d["detections"],
            goals=goals,
            trajectories=trajectories,
            dropped=d["dropped"],
            jpeg=d["jpeg"],
            grid_shape=tuple(d["shape"]),
        )

    def __repr__(self) -> str:
        return (
            f"Frame(frame_id={self.frame_id}, {self.width}x{self.height}, grid {self.grid_shape[0]}x"
            f"{self.grid_shape[1]} @ {self.resolution:g} m, {len(self.goals)} goals)"
        )


class Bench:
    """VEGA-Bench over one shard file or a directory of ``shard-*.mcap`` files.

    Frames are addressed by frame id: ``bench[frame_id]`` / ``bench.frame(frame_id)`` read one frame
    through the MCAP indexes (only the chunk holding it is read and decompressed), ``len(bench)`` is the
    number of accepted frames, and iterating yields frames in ascending id order.

    A ``Bench`` pickles as its path (unpickling opens the files again), so it can be handed to worker
    processes; the native handle itself never crosses a process boundary.

    Raises:
        VegaError: The path is missing, holds no shard, or a shard is truncated or corrupt (the message
            names the file and the reason).
    """

    def __init__(self, path: PathLike) -> None:
        self._path = os.fspath(path)
        self._native = _native._Bench(self._path)
        self._frame_ids: Tuple[int, ...] = tuple(self._native.frame_ids())

    @property
    def path(self) -> str:
        """The path the bench was opened from."""
        return self._path

    @property
    def frame_ids(self) -> Tuple[int, ...]:
        """Accepted frame ids, ascending."""
        return self._frame_ids

    @property
    def shards(self) -> List[Dict[str, Any]]:
        """One dict per shard: ``path``, ``shard_index``, ``frame_start``, ``frame_end`` (exclusive),
        ``n_frames``, ``n_rejects``, ``bytes``, ``n_chunks``, ``seed``, ``source``, ``software_version``,
        ``models``, ``job_spec_toml``."""
        return self._native.shards()

    def __len__(self) -> int:
        return len(self._frame_ids)

    def __contains__(self, frame_id: object) -> bool:
        return isinstance(frame_id, (int, np.integer)) and frame_id >= 0 and self._native.contains(int(frame_id))

    def __iter__(self) -> Iterator[Frame]:
        for frame_id in self._frame_ids:
            yield self.frame(frame_id)

    def __getitem__(self, frame_id: int) -> Frame:
        if not isinstance(frame_id, (int, np.integer)) or isinstance(frame_id, bool):
            raise TypeError(f"a bench is indexed by frame id (an int), got {type(frame_id).__name__}")
        return self.frame(int(frame_id))

    def frame(
        self,
        frame_id: int,
        *,
        image: str = "rgb",
        image_size: Optional[Tuple[int, int]] = None,
        grids: bool = True,
    ) -> Frame:
        """Reads accepted frame ``frame_id``.

        Args:
            frame_id: The frame's id (see :attr:`frame_ids`).
            image: ``"rgb"`` decodes the JPEG to ``rgb``; ``"jpeg"`` keeps the stored bytes in ``jpeg``;
                ``"none"`` skips the image.
            image_size: ``(height, width)`` to resize ``rgb`` to (bilinear, antialiased), in Rust.
            grids: ``False`` leaves ``esdf`` and ``classes`` out (``None``).

        Raises:
            KeyError: The bench has no accepted frame ``frame_id``.
            VegaError: The shard holding it cannot be read.
        """
        if frame_id < 0:
            raise KeyError(f"{self._path} has no frame {frame_id}")
        d = self._native.read_frame(int(frame_id), image, None if image_size is None else tuple(image_size), grids)
        if d is None:
            raise KeyError(f"{self._path} has no accepted frame {frame_id}")
        return Frame._from_dict(d)

    def rejects(self) -> List[Dict[str, Any]]:
        """Rejected frames (``frame_id``, ``timestamp_ns``, ``stage``, ``code``, ``message``), by id."""
        return self._native.rejects()

    def verify(self) -> None:
        """Full integrity check (every CRC, every message decodes); raises :class:`VegaError`."""
        self._native.verify()

    def baseline(self, kind: str = "straight", *, speed: float = 1.0, dt: float = 0.01, horizon: float = 5.0) -> List[Prediction]:
        """A built-in baseline as predictions, for every goal in each of its modalities.

        Args:
            kind: ``"straight"`` (constant ``speed`` toward the goal, sampled every ``dt`` for
                ``horizon`` seconds) or ``"reference"`` (the shards' own MPPI paths).
        Returns:
            ``[(frame_id, goal_index, modality, points)]``, what ``vega eval --baseline KIND`` scores.
        """
        return self._native.baseline(kind, speed, dt, horizon)

    def evaluate(self, predictions: Any, *, as_dataframe: bool = False) -> Any:
        """Shorthand for :func:`evaluate` on this bench."""
        return evaluate(self, predictions, as_dataframe=as_dataframe)

    def __reduce__(self) -> Tuple[Any, Tuple[str]]:
        return (Bench, (self._path,))

    def __repr__(self) -> str:
        return f"Bench({self._path!r}, {len(self)} frames, {len(self.shards)} shards)"


def open(path: PathLike) -> Bench:  # noqa: A001 - the package's entry point, like gzip.open
    """Opens one shard file or a directory of ``shard-*.mcap`` files as a :class:`Bench`.

    Raises:
        VegaError: Missing path, no shards, or a truncated/corrupt shard (message: path and reason).
    """
    return Bench(path)


def _as_points(points: Any, where: str) -> np.ndarray:
    a = np.asarray(points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{where}: points must have shape (N, 2), got {a.shape}")
    return a


def _modality(m: Any, where: str) -> str:
    if m is None:
        return "wp"
    if not isinstance(m, str):
        raise TypeError(f"{where}: the modality must be a string, got {type(m).__name__}")
    if m == "waypoint":
        return "wp"
    if m not in MODALITY_IDS:
        raise ValueError(f"{where}: unknown modality {m!r} (expected 'text', 'box' or 'wp')")
    return m


def _normalize(predictions: Any) -> Tuple[List[int], List[int], List[str], List[np.ndarray]]:
    """Predictions (dict or iterable of tuples) as four parallel lists; rejects duplicates."""
    fids: List[int] = []
    gis: List[int] = []
    mods: List[str] = []
    pts: List[np.ndarray] = []
    seen: Dict[Tuple[int, int, str], int] = {}

    def add(key: Sequence[Any], points: Any, position: int) -> None:
        where = f"prediction {position} {tuple(key)!r}"
        if len(key) not in (2, 3):
            raise ValueError(f"{where}: expected (frame_id, goal_index[, modality])")
        frame_id, goal_index = key[0], key[1]
        if not isinstance(frame_id, (int, np.integer)) or not isinstance(goal_index, (int, np.integer)):
            raise TypeError(f"{where}: frame_id and goal_index must be integers")
        if frame_id < 0 or goal_index < 0 or goal_index >= 2**32:
            raise ValueError(f"{where}: frame_id must be >= 0 and goal_index in [0, 2^32)")
        m = _modality(key[2] if len(key) == 3 else None, where)
        k = (int(frame_id), int(goal_index), m)
        if k in seen:
            raise ValueError(f"{where}: a second prediction for frame {k[0]} goal {k[1]} modality {m} "
                             f"(the first is prediction {seen[k]})")
        seen[k] = position
        fids.append(k[0])
        gis.append(k[1])
        mods.append(m)
        pts.append(_as_points(points, where))

    if isinstance(predictions, Mapping):
        for i, (key, points) in enumerate(predictions.items()):
            add(key if isinstance(key, tuple) else (key,), points, i)
    else:
        for i, item in enumerate(predictions):
            item = tuple(item)
            if len(item) not in (3, 4):
                raise ValueError(f"prediction {i}: expected (frame_id, goal_index[, modality], points), "
                                 f"got {len(item)} fields")
            add(item[:-1], item[-1], i)
    return fids, gis, mods, pts


def evaluate(bench: Union[Bench, PathLike], predictions: Any, *, as_dataframe: bool = False) -> Any:
    """Scores predicted trajectories with the paper's metrics, exactly as ``vega eval --json``.

    Args:
        bench: A :class:`Bench` or the path of a shard / directory.
        predictions: One of
            - a dict ``{(frame_id, goal_index[, modality]): points}``,
            - an iterable of ``(frame_id, goal_index, points)`` or ``(frame_id, goal_index, modality,
              points)`` tuples (e.g. :meth:`Bench.baseline`),
            - the path of a JSON Lines predictions file (the CLI's format, read by the CLI's parser).

            ``points`` is an (N, 2) array of robot-frame ``(x, y)`` in metres, start first; the
            modality is ``"text"``, ``"box"`` or ``"wp"`` (default ``"wp"``). A second prediction for the
            same (frame, goal, modality) is an error, as in the CLI.
        as_dataframe: Return :func:`to_dataframe` of the report (needs pandas).

    Returns:
        The report as a plain dict, the same structure and numbers as ``vega eval --json``:
        ``overall`` and ``per_modality`` rows (``n``, ``progress``, ``collision_rate``, ``clearance``,
        ``n_noncolliding``, ``reached_rate``), ``n_predictions``, ``n_scored``, ``n_missing``, ``errors``
        (predictions that could not be scored, with ``position``, ``code`` and ``message``).
    """
    b = bench if isinstance(bench, Bench) else Bench(bench)
    if isinstance(predictions, (str, os.PathLike)):
        js, _table = _native.evaluate_jsonl(b._native, os.fspath(predictions))
    else:
        fids, gis, mods, pts = _normalize(predictions)
        js, _table = _native.evaluate(b._native, fids, gis, mods, pts)
    report = json.loads(js)
    return to_dataframe(report) if as_dataframe else report


_ROWS = ("n", "progress", "collision_rate", "clearance", "n_noncolliding", "reached_rate")


def to_dataframe(report: Mapping[str, Any]) -> Any:
    """The rows of an :func:`evaluate` report as a pandas DataFrame indexed by modality (the per-modality
    rows in the report's order, then ``overall``)."""
    try:
        import pandas as pd
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("vega_bench.to_dataframe needs pandas: pip install pandas") from e
    rows = dict(report["per_modality"])
    rows["overall"] = report["overall"]
    df = pd.DataFrame([[r[k] for k in _ROWS] for r in rows.values()], index=list(rows), columns=list(_ROWS))
    df.index.name = "modality"
    return df


def format_table(report: Mapping[str, Any]) -> str:
    """The report as the paper's Table 2 text, character for character what ``vega eval`` prints."""

    def line(name: str, r: Mapping[str, Any]) -> str:
        clr = "—" if r["clearance"] is None else f"{r['clearance']:.3f}"
        return (f"{name:<10} {r['n']:>6} {r['progress']:>10.3f} {100.0 * r['collision_rate']:>12.1f} "
                f"{clr:>11} {100.0 * r['reached_rate']:>12.1f}\n")

    out = f"{'modality':<10} {'n':>6} {'progress':>10} {'collision %':>12} {'clearance':>11} {'goal reach %':>12}\n"
    for m, r in report["per_modality"].items():
        out += line(m, r)
    out += line("overall", report["overall"])
    if report["n_missing"] > 0 or report["errors"]:
        out += (f"{report['n_predictions']} predictions, {report['n_scored']} scored, "
                f"{len(report['errors'])} not scored, {report['n_missing']} (goal, modality) pairs without "
                f"a prediction\n")
    return out


def read_predictions(path: PathLike) -> List[Prediction]:
    """Reads a JSON Lines predictions file with the CLI's parser: ``[(frame_id, goal_index, modality,
    points (N, 2) float64)]``. Raises :class:`VegaError` naming the file and line on a bad line."""
    return _native.read_predictions_jsonl(os.fspath(path))


def write_predictions(path: PathLike, predictions: Any) -> None:
    """Writes predictions (any form :func:`evaluate` takes but a path) as JSON Lines for ``vega eval
    --predictions``. Floats are written with ``repr`` (shortest round-trip form)."""
    fids, gis, mods, pts = _normalize(predictions)
    with builtins.open(path, "w", encoding="utf-8") as f:
        for fid, gi, m, p in zip(fids, gis, mods, pts):
            f.write(json.dumps({"frame_id": fid, "goal_index": gi, "modality": m, "points": p.tolist()}))
            f.write("\n")


def straight_line(goal: Tuple[float, float], speed: float = 1.0, dt: float = 0.01, horizon: float = 5.0) -> np.ndarray:
    """The straight-line baseline's path: constant ``speed`` from ``(0, 0)`` toward ``goal``, stopping on
    it, every ``dt`` for ``horizon`` seconds: ``(round(horizon / dt) + 1, 2)`` float64."""
    return _native.straight_line((float(goal[0]), float(goal[1])), speed, dt, horizon)


def esdf(classes: Any, resolution: float = 0.05, origin: Tuple[float, float] = (0.0, -5.0), policy: str = "paper") -> np.ndarray:
    """The paper's visibility-aware signed ESDF of a class grid, computed by the Rust kernel.

    Args:
        classes: (nx, ny) integer array, x-major (``classes[ix, iy]``): 0 free, 1 occupied, 2 unknown.
        resolution: Cell edge (metres).
        origin: Robot-frame ``(x, y)`` of the grid's lower corner (metres).
        policy: ``"paper"``: free cells get the distance to the nearest observed occupied cell;
            ``"unknown_is_obstacle"``: to the nearest occupied or unknown cell. Occupied and unknown cells
            get minus the distance to the nearest free cell.
    Returns:
        (nx, ny) float32 signed distances in metres on cell centres.
    """
    a = np.asarray(classes)
    if a.ndim != 2:
        raise ValueError(f"classes must be a 2-D (nx, ny) array, got shape {a.shape}")
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"classes must be integers 0, 1, 2, got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() > 2):
            raise ValueError("classes must be 0 (free), 1 (occupied) or 2 (unknown)")
        a = a.astype(np.uint8)
    return _native.esdf(a, float(resolution), (float(origin[0]), float(origin[1])), policy)


def mppi_defaults() -> Dict[str, Any]:
    """The paper's MPPI parameters (the defaults of :func:`plan`), by name."""
    return _native.mppi_defaults()


def plan(
    esdf: Any,
    goal: Tuple[float, float],
    resolution: float = 0.05,
    origin: Tuple[float, float] = (0.0, -5.0),
    seed: int = 0,
    *,
    frame_id: int = 0,
    goal_index: int = 0,
    **mppi_params: Any,
) -> Trajectory:
    """Plans one MPPI trajectory from the robot's start ``(0, 0, 0)`` toward ``goal`` (Rust kernel).

    Args:
        esdf: (nx, ny) signed ESDF in metres, x-major (e.g. ``frame.esdf`` or :func:`esdf`).
        goal: Goal ``(x, y)`` in the robot frame (metres).
        resolution, origin: The grid's cell edge and lower corner (metres).
        seed, frame_id, goal_index: The noise key; the pipeline uses the job seed, the frame id and the
            goal index, so ``plan(frame.esdf, g.waypoint, seed=job_seed, frame_id=frame.frame_id,
            goal_index=g.index)`` reproduces the shard's trajectory. Same key, same plan, bit for bit.
        **mppi_params: Overrides of :func:`mppi_defaults` (e.g. ``samples=1024``).
    Returns:
        The plan as a :class:`Trajectory` (path at 100 Hz, poses, controls, cost, reached,
        collision_free, min_clearance, final_dist, closest_dist).
    """
    a = np.asarray(esdf, dtype=np.float32)
    if a.ndim != 2:
        raise ValueError(f"esdf must be a 2-D (nx, ny) array, got shape {a.shape}")
    d = _native.plan(a, (float(goal[0]), float(goal[1])), float(resolution), (float(origin[0]), float(origin[1])),
                     int(seed), int(frame_id), int(goal_index), mppi_params or None)
    return Trajectory._from_dict(d, goal_index=int(goal_index))

