"""The model adapters' plumbing, with stand-in ``moge`` and ``transformers`` modules (no weights here).

The stand-ins return what the real packages document (MoGe-2's ``infer`` dict of tensors with normalised
intrinsics; Florence-2's ``post_process_generation`` dict), so these tests cover everything in the adapters
except the networks themselves. The last test runs the real host: ``vega frame`` with
``python:vega_bench.adapters.moge:infer@synthetic`` and the stand-in ``moge`` on ``PYTHONPATH``.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import synthetic_floor  # noqa: E402

from vega_bench import adapters  # noqa: E402

W, H = 64, 48


def test_pixel_intrinsics_move_the_principal_point_by_half_a_pixel():
    k = adapters.pixel_intrinsics([[0.8, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1]], 640, 480)
    assert k == {"fx": 512.0, "fy": 480.0, "cx": 319.5, "cy": 239.5}
    with pytest.raises(ValueError):
        adapters.pixel_intrinsics([[1, 0], [0, 1]], 4, 4)


def test_check_rgb_says_what_it_got():
    with pytest.raises(ValueError, match="float32"):
        adapters.check_rgb(np.zeros((4, 4, 3), dtype=np.float32))


# A stand-in for MoGe's documented inference code: `moge.model.v2.MoGeModel`.
FAKE_MOGE = textwrap.dedent(
    '''
    import torch
    import numpy as np
    import synthetic_floor

    calls = []

    class MoGeModel(torch.nn.Module):
        @classmethod
        def from_pretrained(cls, name):
            calls.append(("from_pretrained", name))
            return cls()

        def infer(self, image, **kwargs):
            calls.append(("infer", tuple(image.shape), float(image.min()), float(image.max()), kwargs))
            _, h, w = image.shape
            points, mask = synthetic_floor.floor_points(w, h)
            k = synthetic_floor.intrinsics(w, h)
            normalised = [[k["fx"] / w, 0, (k["cx"] + 0.5) / w], [0, k["fy"] / h, (k["cy"] + 0.5) / h], [0, 0, 1]]
            points = np.where(mask[..., None], points, np.inf)
            return {"points": torch.from_numpy(points), "depth": torch.from_numpy(points[..., 2]),
                    "mask": torch.from_numpy(mask), "intrinsics": torch.tensor(normalised, dtype=torch.float32)}
    '''
)


def install_fake_moge(root: Path) -> None:
    pkg = root / "moge" / "model"
    pkg.mkdir(parents=True)
    (root / "moge" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "v2.py").write_text(FAKE_MOGE)


@pytest.fixture()
def fake_moge(tmp_path, monkeypatch):
    pytest.importorskip("torch")
    install_fake_moge(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    for m in [m for m in sys.modules if m == "moge" or m.startswith("moge.")]:
        monkeypatch.delitem(sys.modules, m)
    from vega_bench.adapters import moge

    moge._state.clear()
    monkeypatch.setenv("VEGA_MOGE_DEVICE", "cpu")
    monkeypatch.setenv("VEGA_MOGE_RESOLUTION_LEVEL", "5")
    yield importlib.import_module("moge.model.v2")
    moge._state.clear()


def test_moge_adapter_converts_tensors_masks_and_intrinsics(fake_moge):
    from vega_bench.adapters import moge

    rgb = np.full((H, W, 3), 255, dtype=np.uint8)
    rgb[0, 0] = 0
    out = moge.infer(rgb)
    assert set(out) == {"points", "mask", "intrinsics"}
    assert out["points"].dtype == np.float32 and out["points"].shape == (H, W, 3)
    assert out["mask"].dtype == bool and out["mask"].shape == (H, W)
    assert np.isnan(out["points"][~out["mask"]]).all()
    want, mask = synthetic_floor.floor_points(W, H)
    np.testing.assert_array_equal(out["mask"], mask)
    np.testing.assert_allclose(out["points"][mask], want[mask])
    k = synthetic_floor.intrinsics(W, H)
    for key in k:
        assert out["intrinsics"][key] == pytest.approx(k[key], abs=1e-4), key
    kind, shape, lo, hi, kwargs = fake_moge.calls[-1]
    assert (kind, shape, lo, hi) == ("infer", (3, H, W), 0.0, 1.0), "a (3, H, W) image in [0, 1]"
    assert kwargs == {"resolution_level": 5}
    assert fake_moge.calls[0] == ("from_pretrained", moge.DEFAULT_CHECKPOINT)
    moge.infer(rgb)
    assert sum(c[0] == "from_pretrained" for c in fake_moge.calls) == 1, "the model is loaded once"
    assert moge.MODELS() == [f"MoGe-2 ({moge.DEFAULT_CHECKPOINT})"]


def test_missing_packages_say_how_to_install_them(monkeypatch):
    from vega_bench.adapters import florence2, moge

    moge._state.clear()
    florence2._state.clear()
    monkeypatch.setitem(sys.modules, "moge", None)
    monkeypatch.setitem(sys.modules, "moge.model", None)
    monkeypatch.setitem(sys.modules, "moge.model.v2", None)
    with pytest.raises(ImportError, match="pip install git\\+https://github.com/microsoft/MoGe.git"):
        moge.infer(np.zeros((H, W, 3), dtype=np.uint8))
    monkeypatch.setitem(sys.modules, "transformers", None)
    with pytest.raises(ImportError, match="pip install transformers"):
        florence2.detect(np.zeros((H, W, 3), dtype=np.uint8))


class FakeInputs(dict):
    def to(self, device, dtype):
        self["moved"] = (device, dtype)
        return self


class FakeProcessor:
    def __init__(self):
        self.seen = []

    def __call__(self, text, images, return_tensors):
        self.seen.append(("call", text, images.size, return_tensors))
        return FakeInputs(input_ids="ids", pixel_values="pixels")

    def batch_decode(self, ids, skip_special_tokens):
        self.seen.append(("decode", ids, skip_special_tokens))
        return ["</s><s>chair<loc_1><loc_2><loc_3><loc_4></s>"]

    def post_process_generation(self, text, task, image_size):
        self.seen.append(("post", task, image_size))
        return {"<OD>": {"bboxes": [[1.5, 2.0, 30.0, 40.0]], "labels": ["chair"]}}


class FakeModel:
    def __init__(self):
        self.kwargs = None

    def to(self, device):
        return self

    def eval(self):
        return self

    def generate(self, **kwargs):
        self.kwargs = kwargs
        return "generated"


def test_florence2_adapter_runs_the_od_task_and_parses_its_boxes(monkeypatch):
    pytest.importorskip("torch")
    pytest.importorskip("PIL")
    from vega_bench.adapters import florence2

    processor, model = FakeProcessor(), FakeModel()
    fake = types.ModuleType("transformers")
    fake.AutoProcessor = types.SimpleNamespace(from_pretrained=lambda name, trust_remote_code: processor)
    fake.AutoModelForCausalLM = types.SimpleNamespace(
        from_pretrained=lambda name, torch_dtype, trust_remote_code: model
    )
    monkeypatch.setitem(sys.modules, "transformers", fake)
    monkeypatch.setenv("VEGA_FLORENCE2_DEVICE", "cpu")
    florence2._state.clear()
    out = florence2.detect(np.zeros((H, W, 3), dtype=np.uint8))
    florence2._state.clear()
    assert out == {"detections": {"bboxes": [[1.5, 2.0, 30.0, 40.0]], "labels": ["chair"]}}
    assert processor.seen[0][:3] == ("call", "<OD>", (W, H))
    assert ("post", "<OD>", (W, H)) in processor.seen
    assert ("decode", "generated", False) in processor.seen
    assert model.kwargs["num_beams"] == 3 and model.kwargs["do_sample"] is False
    assert model.kwargs["input_ids"] == "ids" and model.kwargs["pixel_values"] == "pixels"


def test_od_output_parsing_rejects_malformed_answers():
    from vega_bench.adapters import florence2

    assert florence2.from_od_output({"bboxes": [[0, 1, 2, 3]], "labels": ["a"]}) == {
        "bboxes": [[0.0, 1.0, 2.0, 3.0]],
        "labels": ["a"],
    }
    for bad in [{"<OD>": {"bboxes": [[0, 1, 2]], "labels": ["a"]}}, {"labels": []}, "text"]:
        with pytest.raises(ValueError):
            florence2.from_od_output(bad)


def test_vega_frame_runs_the_moge_adapter_through_the_embedded_interpreter(vega_bin, tmp_path):
    pytest.importorskip("torch")
    install_fake_moge(tmp_path)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), str(HERE), env.get("PYTHONPATH", "")])
    env["VEGA_MOGE_DEVICE"] = "cpu"
    r = subprocess.run(
        [str(vega_bin), "frame", "--source", "python:vega_bench.adapters.moge:infer@synthetic:0:160x120", "--json"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    v = json.loads(r.stdout)
    assert v["status"] == "ok", v
    assert v["camera_height_m"] == pytest.approx(synthetic_floor.CAMERA_HEIGHT, abs=0.02)
    assert abs(v["pitch_deg"]) == pytest.approx(synthetic_floor.PITCH_DEG, abs=0.5)
