"""MoGe-2 metric point maps: ``python:vega_bench.adapters.moge:infer@SOURCE``.

MoGe-2 (Wang et al., 2025) predicts, from one RGB image, a metric point map in the OpenCV camera frame, a
validity mask and the camera intrinsics: exactly what vega's geometry needs. This adapter loads
``moge.model.v2.MoGeModel.from_pretrained(CHECKPOINT)`` once (lazily, on the first frame), runs
``model.infer(image)`` on the ``(3, H, W)`` float image in [0, 1], and returns the ``points`` (float32,
non-finite where the mask is off), the ``mask`` and the ``intrinsics`` converted from MoGe's normalised
matrix to pixels (:func:`vega_bench.adapters.pixel_intrinsics`). Output maps have the input's size.

Environment:

* ``VEGA_MOGE_MODEL``: checkpoint, a Hugging Face id or a local ``model.pt`` (default
  ``Ruicheng/moge-2-vitl-normal``);
* ``VEGA_MOGE_DEVICE``: torch device (default ``cuda`` when available, else ``cpu``);
* ``VEGA_MOGE_FP16=1``: half-precision inference (``use_fp16=True``);
* ``VEGA_MOGE_RESOLUTION_LEVEL``: 0–9, MoGe's ``resolution_level`` (its default when unset).

Requires ``torch`` and the ``moge`` package: ``pip install git+https://github.com/microsoft/MoGe.git``.
Not run in vega's tests (no weights there): its conversions are tested with a stand-in model.
"""

from __future__ import annotations

import os
from typing import Any, Dict, List

import numpy as np

from . import check_rgb, missing_package, pixel_intrinsics, torch_device

DEFAULT_CHECKPOINT = "Ruicheng/moge-2-vitl-normal"

_state: Dict[str, Any] = {}


def checkpoint() -> str:
    return os.environ.get("VEGA_MOGE_MODEL", DEFAULT_CHECKPOINT)


def MODELS() -> List[str]:  # noqa: N802 -- the name vega looks up
    return [f"MoGe-2 ({checkpoint()})"]


def load() -> Any:
    """The model, loaded on first use (kept for later frames)."""
    if "model" not in _state:
        try:
            import torch  # noqa: F401
            from moge.model.v2 import MoGeModel
        except ImportError as e:
            raise missing_package(
                "vega_bench.adapters.moge", ["torch", "moge"], "pip install git+https://github.com/microsoft/MoGe.git", e
            ) from e
        device = torch_device("VEGA_MOGE_DEVICE")
        model = MoGeModel.from_pretrained(checkpoint()).to(device)
        model.eval()
        _state["model"], _state["device"] = model, device
    return _state["model"]


def infer_kwargs() -> Dict[str, Any]:
    """Keyword arguments of ``MoGeModel.infer`` set by the environment."""
    kwargs: Dict[str, Any] = {}
    if os.environ.get("VEGA_MOGE_FP16", "") in ("1", "true", "yes"):
        kwargs["use_fp16"] = True
    level = os.environ.get("VEGA_MOGE_RESOLUTION_LEVEL")
    if level:
        kwargs["resolution_level"] = int(level)
    return kwargs


def from_moge_output(output: Dict[str, Any], width: int, height: int) -> Dict[str, Any]:
    """vega's dict from MoGe's ``infer`` output (tensors or arrays with keys points, mask, intrinsics)."""

    def array(key: str) -> np.ndarray:
        if key not in output:
            raise KeyError(f"MoGe's output has no {key!r} (keys: {sorted(output)})")
        value = output[key]
        if hasattr(value, "detach"):
            value = value.detach().float().cpu().numpy() if key != "mask" else value.detach().cpu().numpy()
        return np.asarray(value)

    points = np.ascontiguousarray(array("points"), dtype=np.float32)
    if points.shape != (height, width, 3):
        raise ValueError(f"MoGe returned points of shape {points.shape}, expected {(height, width, 3)}")
    mask = array("mask").astype(bool)
    points[~mask] = np.nan
    return {"points": points, "mask": mask, "intrinsics": pixel_intrinsics(array("intrinsics"), width, height)}


def infer(rgb: np.ndarray) -> Dict[str, Any]:
    """MoGe-2 on one ``(H, W, 3)`` uint8 image: ``{"points", "mask", "intrinsics"}``."""
    rgb = check_rgb(rgb)
    model = load()
    import torch

    height, width = rgb.shape[:2]
    image = torch.from_numpy(np.ascontiguousarray(rgb)).to(_state["device"]).permute(2, 0, 1).float().div(255.0)
    with torch.inference_mode():
        output = model.infer(image, **infer_kwargs())
    return from_moge_output(output, width, height)
