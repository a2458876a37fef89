"""MoGe-2 geometry and Florence-2 detections on the same frame: the paper's perception front end.

``python:vega_bench.adapters.combined:infer@video:clip.mp4@5`` gives every sampled frame a MoGe-2 point map,
mask and intrinsics (:mod:`vega_bench.adapters.moge`) and Florence-2 ``<OD>`` boxes
(:mod:`vega_bench.adapters.florence2`); both read their checkpoints and devices from the environment
variables documented there.
"""

from __future__ import annotations

from typing import Any, Dict, List

import numpy as np

from . import check_rgb, florence2, moge


def MODELS() -> List[str]:  # noqa: N802 -- the name vega looks up
    return moge.MODELS() + florence2.MODELS()


def infer(rgb: np.ndarray) -> Dict[str, Any]:
    """``{"points", "mask", "intrinsics", "detections"}`` for one ``(H, W, 3)`` uint8 image."""
    rgb = check_rgb(rgb)
    out = moge.infer(rgb)
    out.update(florence2.detect(rgb))
    return out
