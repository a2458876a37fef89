"""Stand-in model for vega's ``python:`` source tests: a flat floor seen by a pinhole camera, one box.

``floor(rgb)`` ignores the pixels and returns what a monocular geometry model would for a camera
``CAMERA_HEIGHT`` metres above an empty floor, pitched down ``PITCH_DEG``: the OpenCV-frame point map (NaN
above the horizon and beyond ``MAX_RANGE``), its mask, pixel intrinsics and one detection. The other
functions misbehave on purpose, one way each, for the error tests. Imported by vega with this folder on
``PYTHONPATH``; it needs numpy only.
"""

from __future__ import annotations

import math

import numpy as np

CAMERA_HEIGHT = 1.2
PITCH_DEG = 20.0
MAX_RANGE = 8.0
FOCAL_PER_WIDTH = 0.8
BOX = [0.4, 0.6, 0.6, 0.9]  # fractions of (W, H, W, H)

MODELS = ["synthetic floor (test stand-in)"]


def intrinsics(width: int, height: int) -> dict:
    f = FOCAL_PER_WIDTH * width
    return {"fx": f, "fy": f, "cx": (width - 1) / 2.0, "cy": (height - 1) / 2.0}


def floor_points(width: int, height: int) -> tuple:
    k = intrinsics(width, height)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([(u - k["cx"]) / k["fx"], (v - k["cy"]) / k["fy"], np.ones_like(u)], axis=-1)
    pitch = math.radians(PITCH_DEG)
    up = np.array([0.0, -math.cos(pitch), -math.sin(pitch)])  # world up in the camera frame
    along_up = rays @ up
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -CAMERA_HEIGHT / along_up
    points = rays * t[..., None]
    valid = (along_up < 0) & (np.linalg.norm(points, axis=-1) < MAX_RANGE)
    points[~valid] = np.nan
    return points.astype(np.float32), valid


def floor(rgb: np.ndarray) -> dict:
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3, (rgb.dtype, rgb.shape)
    height, width = rgb.shape[:2]
    points, mask = floor_points(width, height)
    box = [BOX[0] * width, BOX[1] * height, BOX[2] * width, BOX[3] * height]
    return {"points": points, "mask": mask, "intrinsics": intrinsics(width, height),
            "detections": [{"label": "box", "bbox": box}]}


def floor_mean_colour(rgb: np.ndarray) -> dict:
    """The floor, with the image's mean red value as the label (checks the pixels reach Python)."""
    out = floor(rgb)
    out["detections"] = {"bboxes": np.array([out["detections"][0]["bbox"]]), "labels": [f"red{int(rgb[..., 0].mean())}"]}
    return out


def floor_no_intrinsics(rgb: np.ndarray) -> dict:
    out = floor(rgb)
    del out["intrinsics"]
    return out


def detections_only(rgb: np.ndarray) -> dict:
    height, width = rgb.shape[:2]
    return {"detections": {"<OD>": {"bboxes": [[1.0, 2.0, width / 2.0, height / 2.0]], "labels": ["thing"]}}}


def raises(rgb: np.ndarray) -> dict:
    raise ValueError("model exploded on purpose")


def not_a_dict(rgb: np.ndarray):
    return [1, 2, 3]


def wrong_shape(rgb: np.ndarray) -> dict:
    height, width = rgb.shape[:2]
    return {"points": np.zeros((height, width), dtype=np.float32)}


def wrong_dtype(rgb: np.ndarray) -> dict:
    height, width = rgb.shape[:2]
    return {"points": np.zeros((height, width, 3), dtype=np.int32)}


def unknown_key(rgb: np.ndarray) -> dict:
    out = floor(rgb)
    out["point"] = out.pop("points")
    return out


def bad_box(rgb: np.ndarray) -> dict:
    out = floor(rgb)
    out["detections"] = [{"label": "box", "bbox": [1, 2, 3]}]
    return out


def normalised_intrinsics(rgb: np.ndarray) -> dict:
    out = floor(rgb)
    out["intrinsics"] = [[0.8, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1]]
    return out


NOT_CALLABLE = 3
