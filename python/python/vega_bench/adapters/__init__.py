"""Model adapters for vega's ``python:MODULE:FUNCTION@SOURCE`` frame source.

``vega generate`` / ``vega frame`` with ``--source python:vega_bench.adapters.moge:infer@video:clip.mp4@5``
decode the video in Rust, call ``infer(rgb)`` here for every frame, and run the geometry, goals and MPPI on
what it returns. An adapter is any function ``f(rgb) -> dict``:

* ``rgb``: ``numpy.uint8`` array, shape ``(H, W, 3)``, C-contiguous, RGB order.
* returns a dict with any of (no other keys):

  - ``"points"``: ``(H, W, 3)`` float32 point map in metres, OpenCV camera axes (x right, y down, z
    forward);
  - ``"mask"``: ``(H, W)`` bool or uint8, true where the point is valid (non-finite points are invalid
    anyway);
  - ``"detections"``: ``[{"label": str, "bbox": [x1, y1, x2, y2]}, ...]`` or Florence-2's
    ``{"bboxes": [[x1, y1, x2, y2], ...], "labels": [...]}``, boxes in pixels;
  - ``"intrinsics"``: pixels with pixel centres at integer coordinates, ``{"fx", "fy", "cx", "cy"}`` or a 3×3
    matrix (see :func:`pixel_intrinsics` for MoGe-2's normalised matrices).

  What it leaves out comes from ``SOURCE`` (a video has RGB only, so with ``video:`` the points are
  required); intrinsics known to neither are fitted to the points.

A module may define ``MODELS``: a list of strings, or a function returning one, naming the models and
checkpoints; vega records it in every shard's metadata.

Calls are serialised by vega (one frame at a time inside Python), so an adapter may keep one model
instance without locking. The adapters here load their model lazily on the first call; which checkpoint
and device they use is set by environment variables documented in each module.

Shipped adapters (none of them has been run against real weights in vega's own tests, which have no
network and no GPU; their tensor plumbing is tested with stand-in models):

* :mod:`vega_bench.adapters.moge` -- MoGe-2 metric point maps (``pip install git+https://github.com/microsoft/MoGe.git``);
* :mod:`vega_bench.adapters.florence2` -- Florence-2 ``<OD>`` detections (``pip install transformers timm einops``);
* :mod:`vega_bench.adapters.combined` -- both, the paper's perception front end.
"""

from __future__ import annotations

import os
from typing import Any, Dict, Sequence

import numpy as np

__all__ = ["pixel_intrinsics", "check_rgb", "torch_device", "missing_package"]


def pixel_intrinsics(normalized: Any, width: int, height: int) -> Dict[str, float]:
    """Converts MoGe-2's normalised intrinsics to vega's pixel convention.

    MoGe-2 (utils3d) normalises image coordinates so the image spans [0, 1] and pixel ``u``'s centre is at
    ``(u + 0.5) / W``; vega puts pixel centres at integer coordinates. So ``fx = K[0][0]·W`` and
    ``cx = K[0][2]·W − 0.5`` (the same with ``H`` for y).
    """
    k = np.asarray(normalized, dtype=np.float64)
    if k.shape != (3, 3):
        raise ValueError(f"intrinsics have shape {k.shape}, expected (3, 3)")
    return {
        "fx": float(k[0, 0] * width),
        "fy": float(k[1, 1] * height),
        "cx": float(k[0, 2] * width - 0.5),
        "cy": float(k[1, 2] * height - 0.5),
    }


def check_rgb(rgb: Any) -> np.ndarray:
    """The ``(H, W, 3)`` uint8 image an adapter was given, or a ``ValueError`` saying what it is instead."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {a.dtype} of shape {a.shape}")
    return a


def torch_device(variable: str) -> str:
    """The torch device named by environment ``variable``, else ``cuda`` when available, else ``cpu``."""
    name = os.environ.get(variable)
    if name:
        return name
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def missing_package(adapter: str, packages: Sequence[str], install: str, error: BaseException) -> ImportError:
    """An ``ImportError`` that says which adapter needs which packages and how to install them."""
    return ImportError(
        f"{adapter} needs {', '.join(packages)}, which could not be imported ({error}). Install with: {install}"
    )
