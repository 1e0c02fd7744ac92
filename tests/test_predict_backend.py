"""dipe predict's runtime choice: ONNX Runtime on the CPU when it pays and is exact enough, else PyTorch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from test_predict_fixtures import make_checkpoint, one_thread  # noqa: F401 - autouse fixture

import dipe.apps.predict.backend as backend
from dipe.apps.predict import choose_backend, collect_inputs, first_frame, total_frames
from dipe.cli import main

pytest.importorskip("onnxruntime", reason="the ONNX backend needs onnxruntime: pip install 'dipe[export]'")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("backend") / "tiny.ckpt", seed=1)


@pytest.fixture(scope="module")
def estimator(checkpoint):
    """The checkpoint's network on the CPU: ``auto`` considers ONNX Runtime only there."""
    from dipe.inference import DepthEstimator

    return DepthEstimator.from_checkpoint(checkpoint, device="cpu")


def _frames(n: int, height: int = 50, width: int = 90) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(3)
    return [torch.rand(3, height, width, generator=g) for _ in range(n)]


def test_auto_keeps_pytorch_for_few_frames_and_says_why(estimator):
    choice = choose_backend(estimator, "auto", frames=3, sample=_frames(1))
    assert choice.name == "pytorch" and choice.model is estimator
    assert "too few" in choice.reason and "3 frames" in choice.reason


def test_auto_takes_onnx_when_the_frames_repay_the_export_and_it_matches_pytorch(estimator):
    frames = int(backend.EXPORT_PIXEL_FRAMES // (estimator.height * estimator.width)) + 1
    sample = _frames(2)
    choice = choose_backend(estimator, "auto", frames=frames, sample=sample)
    assert choice.name == "onnx" and "matches PyTorch" in choice.reason
    x = torch.rand(2, 3, estimator.height, estimator.width)
    ours, theirs = estimator.predict_batch(x), choice.model.predict_batch(x)
    assert float((theirs - ours).abs().max() / ours.abs().max()) <= backend.RTOL


def test_auto_without_onnxruntime_runs_pytorch_and_names_the_extra(estimator, monkeypatch):
    monkeypatch.setattr(backend, "_onnx_available", lambda: False)
    choice = choose_backend(estimator, "auto", frames=10**6)
    assert choice.name == "pytorch" and "pip install 'dipe[export]'" in choice.reason


class _Off:
    """An 'exported' model 1% off PyTorch: what a broken export or runtime would give."""

    def __init__(self, estimator) -> None:
        self.estimator, self.height, self.width = estimator, estimator.height, estimator.width

    def predict_batch(self, images):
        return self.estimator.predict_batch(images) * 1.01


def test_an_export_off_by_more_than_the_tolerance_falls_back_or_refuses(estimator, monkeypatch):
    monkeypatch.setattr(backend, "_export_onnx", _Off)
    warnings: list[str] = []
    choice = choose_backend(estimator, "auto", frames=10**6, sample=_frames(1), warn=warnings.append)
    assert choice.name == "pytorch" and choice.model is estimator
    assert len(warnings) == 1 and "1.0e-02" in warnings[0] and "above 0.0001" in warnings[0]
    with pytest.raises(ValueError, match="--backend onnx: .*differs from PyTorch"):
        choose_backend(estimator, "onnx", frames=1, sample=_frames(1))


def test_an_unknown_backend_is_named(estimator):
    with pytest.raises(ValueError, match="'tensorrt'"):
        choose_backend(estimator, "tensorrt")


def test_cli_backends_write_the_same_depth_and_print_their_choice(tmp_path, checkpoint, capsys):
    rng = np.random.default_rng(0)
    png = tmp_path / "street.png"
    Image.fromarray(rng.integers(0, 256, (77, 123, 3), dtype=np.uint8)).save(png)
    depth = {}
    for name in ("pytorch", "onnx"):
        out = tmp_path / name
        rc = main(["predict", str(png), "--checkpoint", str(checkpoint), "--out", str(out), "--no-progress",
                   "--backend", name])  # fmt: skip
        printed = capsys.readouterr().out
        assert rc == 0 and f"depth network: {name} (asked for" in printed
        depth[name] = np.load(out / "street_depth.npy")
        assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
    np.testing.assert_allclose(depth["onnx"], depth["pytorch"], rtol=1e-4)
    rc = main(["predict", str(png), "--checkpoint", str(checkpoint), "--out", str(tmp_path / "auto"), "--no-progress"])
    assert rc == 0 and "depth network: pytorch (1 frame at" in capsys.readouterr().out


def test_frame_count_and_first_frame_of_images(tmp_path):
    for i, size in enumerate([(40, 30), (64, 48)]):
        Image.fromarray(np.full((size[1], size[0], 3), 51 * i, dtype=np.uint8)).save(tmp_path / f"f{i}.png")
    items = collect_inputs([str(tmp_path)])
    assert total_frames(items) == 2
    (sample,) = first_frame(items)
    assert sample.shape == (3, 30, 40) and float(sample.max()) == 0.0


def test_a_video_through_onnx_gives_every_frame_and_the_pytorch_depth(tmp_path, checkpoint, capsys):
    # Videos are where auto picks ONNX Runtime; the runner must work with it as with PyTorch.
    av = pytest.importorskip("av", reason="video tests need PyAV: pip install 'dipe[video]'")
    video = tmp_path / "drive.mp4"
    with av.open(str(video), "w") as container:
        stream = container.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = 96, 54, "yuv420p"
        rng = np.random.default_rng(2)
        for _ in range(5):
            frame = av.VideoFrame.from_ndarray(rng.integers(0, 256, (54, 96, 3), dtype=np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    items = collect_inputs([str(video)])
    assert total_frames(items) == 5 and first_frame(items)[0].shape == (3, 54, 96)
    depth = {}
    for name in ("pytorch", "onnx"):
        out = tmp_path / name
        args = ["predict", str(video), "--checkpoint", str(checkpoint), "--out", str(out), "--no-progress",
                "--no-video", "--backend", name]  # fmt: skip
        assert main(args) == 0, capsys.readouterr().err
        depth[name] = [np.load(p) for p in sorted(out.glob("drive_*_depth.npy"))]
    assert len(depth["onnx"]) == len(depth["pytorch"]) == 5
    for a, b in zip(depth["onnx"], depth["pytorch"], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4)
