"""Florence-2 ``<OD>`` object detections: ``python:vega_bench.adapters.florence2:detect@SOURCE``.

Florence-2 (Xiao et al., 2024) answers the ``<OD>`` task prompt with labelled pixel boxes. This adapter
loads ``AutoProcessor`` and ``AutoModelForCausalLM`` for the checkpoint with ``trust_remote_code=True``, as
the model card documents, once (lazily), and per frame runs ``processor(text="<OD>", images=...)``,
``model.generate(...)`` (3 beams, greedy, up to 1024 new tokens), ``processor.batch_decode(...,
skip_special_tokens=False)`` and ``processor.post_process_generation(text, task="<OD>",
image_size=(W, H))``, returning ``{"detections": {"bboxes": [...], "labels": [...]}}``.

Used alone it gives detections only, so its ``SOURCE`` must give geometry (``rgbd:``, ``precomputed:``,
``synthetic``); over a video use :mod:`vega_bench.adapters.combined`.

Environment:

* ``VEGA_FLORENCE2_MODEL``: checkpoint (default ``microsoft/Florence-2-large``);
* ``VEGA_FLORENCE2_DEVICE``: torch device (default ``cuda`` when available, else ``cpu``); float16 on CUDA,
  float32 otherwise.

Requires ``torch``, ``transformers``, ``pillow`` and the checkpoint's remote-code dependencies (``timm``,
``einops``): ``pip install transformers timm einops pillow``. Not run in vega's tests (no weights there):
its output parsing is tested.
"""

from __future__ import annotations

import os
from typing import Any, Dict, List

import numpy as np

from . import check_rgb, missing_package, torch_device

DEFAULT_CHECKPOINT = "microsoft/Florence-2-large"
TASK = "<OD>"

_state: Dict[str, Any] = {}


def checkpoint() -> str:
    return os.environ.get("VEGA_FLORENCE2_MODEL", DEFAULT_CHECKPOINT)


def MODELS() -> List[str]:  # noqa: N802 -- the name vega looks up
    return [f"Florence-2 <OD> ({checkpoint()})"]


def load() -> Any:
    """(processor, model), loaded on first use."""
    if "model" not in _state:
        try:
            import torch
            from transformers import AutoModelForCausalLM, AutoProcessor
        except ImportError as e:
            raise missing_package(
                "vega_bench.adapters.florence2",
                ["torch", "transformers"],
                "pip install transformers timm einops pillow",
                e,
            ) from e
        device = torch_device("VEGA_FLORENCE2_DEVICE")
        dtype = torch.float16 if str(device).startswith("cuda") else torch.float32
        model = AutoModelForCausalLM.from_pretrained(checkpoint(), torch_dtype=dtype, trust_remote_code=True).to(device)
        model.eval()
        processor = AutoProcessor.from_pretrained(checkpoint(), trust_remote_code=True)
        _state.update(model=model, processor=processor, device=device, dtype=dtype)
    return _state["processor"], _state["model"]


def from_od_output(parsed: Any) -> Dict[str, List[Any]]:
    """``{"bboxes", "labels"}`` from ``post_process_generation``'s output (bare or under ``"<OD>"``)."""
    od = parsed.get(TASK, parsed) if isinstance(parsed, dict) else None
    if not isinstance(od, dict) or "bboxes" not in od or "labels" not in od:
        raise ValueError(f"unexpected Florence-2 {TASK} output: {parsed!r}")
    boxes = [[float(c) for c in b] for b in od["bboxes"]]
    labels = [str(label) for label in od["labels"]]
    if len(boxes) != len(labels) or any(len(b) != 4 for b in boxes):
        raise ValueError(f"Florence-2 {TASK} output has {len(boxes)} boxes and {len(labels)} labels: {od!r}")
    return {"bboxes": boxes, "labels": labels}


def detect(rgb: np.ndarray) -> Dict[str, Any]:
    """Florence-2 ``<OD>`` on one ``(H, W, 3)`` uint8 image: ``{"detections": {"bboxes", "labels"}}``."""
    rgb = check_rgb(rgb)
    processor, model = load()
    import torch
    from PIL import Image

    image = Image.fromarray(rgb)
    inputs = processor(text=TASK, images=image, return_tensors="pt").to(_state["device"], _state["dtype"])
    with torch.inference_mode():
        generated = model.generate(
            input_ids=inputs["input_ids"],
            pixel_values=inputs["pixel_values"],
            max_new_tokens=1024,
            num_beams=3,
            do_sample=False,
        )
    text = processor.batch_decode(generated, skip_special_tokens=False)[0]
    parsed = processor.post_process_generation(text, task=TASK, image_size=(image.width, image.height))
    return {"detections": from_od_output(parsed)}
