"""Exported graphs equal PyTorch (1e-4 relative) at batch 1 and 3; dipe predict --onnx equals the checkpoint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from test_predict_fixtures import make_checkpoint, one_thread  # noqa: F401 - autouse fixture

from dipe.apps.export import export_depth
from dipe.cli import main
from dipe.inference.onnx import OnnxDepthEstimator

pytest.importorskip("onnxruntime", reason="ONNX export tests need onnxruntime: pip install 'dipe[export]'")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.ckpt", seed=1)


@pytest.fixture(scope="module")
def estimators(checkpoint):
    from dipe.inference import DepthEstimator, PoseEstimator

    return DepthEstimator.from_checkpoint(checkpoint, device="cpu"), PoseEstimator.from_checkpoint(checkpoint, "cpu")


@pytest.fixture(scope="module")
def onnx_files(tmp_path_factory, checkpoint) -> tuple[Path, Path]:
    """Exported once through the CLI (depth + pose); the tests below check what it wrote."""
    out = tmp_path_factory.mktemp("onnx") / "depth.onnx"
    assert main(["export", "--checkpoint", str(checkpoint), "--format", "onnx", "--out", str(out), "--pose"]) == 0
    return out, out.with_name("depth_pose.onnx")


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("batch", [1, 3])
def test_onnx_depth_matches_pytorch(onnx_files, estimators, batch):
    import onnxruntime as ort

    depth_model, _ = estimators
    session = ort.InferenceSession(str(onnx_files[0]), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["images"]
    assert [o.name for o in session.get_outputs()] == ["depth", "disparity"]
    x = torch.rand(batch, 3, depth_model.height, depth_model.width, generator=torch.Generator().manual_seed(batch))
    depth, disp = session.run(None, {"images": x.numpy()})
    expected = depth_model.predict_batch(x).numpy()
    assert depth.shape == (batch, 1, depth_model.height, depth_model.width)
    assert _rel(depth, expected) < 1e-4
    np.testing.assert_allclose(depth * disp, 1.0, rtol=1e-5)
    assert depth.min() >= depth_model.min_depth * 0.999 and depth.max() <= depth_model.max_depth * 1.001


@pytest.mark.parametrize("batch", [1, 3])
def test_onnx_pose_matches_pytorch(onnx_files, estimators, batch):
    import onnxruntime as ort

    _, pose_model = estimators
    session = ort.InferenceSession(str(onnx_files[1]), providers=["CPUExecutionProvider"])
    frames = torch.rand(batch, 3, 3, pose_model.height, pose_model.width, generator=torch.Generator().manual_seed(7))
    (T,) = session.run(None, {"frames": frames.numpy()})
    expected = pose_model.predict(frames, pose_model.offsets).numpy()
    assert T.shape == (batch, 2, 4, 4)
    assert _rel(T, expected) < 1e-4


@pytest.mark.filterwarnings("ignore:`torch.jit:FutureWarning")
def test_torchscript_depth_matches_pytorch(tmp_path, estimators):
    """From an estimator object (no checkpoint path), reloaded from disk, at batch 1 and 3."""
    depth_model, _ = estimators
    result = export_depth(depth_model, "torchscript", tmp_path / "depth.pt")
    assert result.depth_error < 1e-4 and result.pose is None
    loaded = torch.jit.load(str(tmp_path / "depth.pt"))
    for batch in (1, 3):
        x = torch.rand(batch, 3, depth_model.height, depth_model.width)
        with torch.no_grad():
            depth, disp = loaded(x)
        assert _rel(depth.numpy(), depth_model.predict_batch(x).numpy()) < 1e-4
    assert [p.name for p in tmp_path.iterdir()] == ["depth.pt"]  # no temporary files left


def test_predict_through_onnx_equals_checkpoint(tmp_path, onnx_files, checkpoint, capsys):
    from PIL import Image

    rgb = np.random.default_rng(0).integers(0, 256, (77, 123, 3), dtype=np.uint8)
    Image.fromarray(rgb).save(tmp_path / "a.png")
    for name, flag, model in (("ckpt", "--checkpoint", checkpoint), ("onnx", "--onnx", onnx_files[0])):
        out = tmp_path / name
        rc = main(["predict", str(tmp_path / "a.png"), flag, str(model), "--out", str(out), "--no-progress"])
        assert rc == 0, capsys.readouterr().err
    a, b = np.load(tmp_path / "onnx" / "a_depth.npy"), np.load(tmp_path / "ckpt" / "a_depth.npy")
    assert a.shape == (77, 123)
    assert _rel(a, b) < 1e-4


def test_the_onnx_runner_is_the_librarys_and_the_old_name_still_works():
    import dipe.apps.export
    import dipe.apps.predict.backend

    assert dipe.apps.export.OnnxDepthEstimator is OnnxDepthEstimator
    assert dipe.apps.predict.backend.OnnxDepthEstimator is OnnxDepthEstimator
    assert OnnxDepthEstimator.__module__ == "dipe.inference.onnx"


def test_onnx_estimator_reads_the_network_size(onnx_files, estimators):
    onnx_model = OnnxDepthEstimator(onnx_files[0])
    assert (onnx_model.height, onnx_model.width) == (estimators[0].height, estimators[0].width)
    with pytest.raises(ValueError, match="takes images"):
        onnx_model.predict_batch(torch.rand(1, 3, 32, 32))
    with pytest.raises(ValueError, match="not a dipe depth export"):
        OnnxDepthEstimator(onnx_files[1])  # the pose graph


def test_bad_export_requests(tmp_path, checkpoint, estimators, capsys):
    with pytest.raises(ValueError, match="format"):
        export_depth(checkpoint, "tflite", tmp_path / "x")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        export_depth(checkpoint, "onnx", tmp_path / "missing" / "x.onnx")
    with pytest.raises(ValueError, match="pose"):
        export_depth(estimators[0], "onnx", tmp_path / "x.onnx", pose=True)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not onnx")
    with pytest.raises(ValueError, match="junk.onnx"):
        OnnxDepthEstimator(junk)
    not_ckpt = tmp_path / "x.ckpt"
    not_ckpt.write_text("nope")
    assert main(["export", "--checkpoint", str(not_ckpt), "--out", str(tmp_path / "y.onnx")]) == 2
    assert "x.ckpt" in capsys.readouterr().err
    # Options that contradict each other, refused before the checkpoint is read (it is a text file here).
    for argv, message in (
        (["--out", str(tmp_path / "d.txt")], "name the onnx file with .onnx"),
        (["--format", "torchscript", "--out", str(tmp_path / "d.onnx")], "name the torchscript file with .pt"),
        (["--format", "safetensors", "--pose", "--out", str(tmp_path / "m")], "--pose is for onnx and torchscript"),
    ):
        assert main(["export", "--checkpoint", str(not_ckpt), *argv]) == 2
        assert message in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.onnx", "x.ckpt"]


def test_export_at_an_overridden_size_still_matches_pytorch(tmp_path, checkpoint, capsys):
    from dipe.inference import DepthEstimator

    out = tmp_path / "small.onnx"
    size = ["--data.height", "96", "--data.width", "128"]
    assert main(["export", "--checkpoint", str(checkpoint), "--out", str(out), *size]) == 0
    assert "max relative difference to PyTorch" in capsys.readouterr().out
    onnx_model = OnnxDepthEstimator(out)
    assert (onnx_model.height, onnx_model.width) == (96, 128)  # the checkpoint was trained at 64x96
    small = {"data.height": 96, "data.width": 128}
    torch_model = DepthEstimator.from_checkpoint(checkpoint, device="cpu", overrides=small)
    x = torch.rand(2, 3, 96, 128, generator=torch.Generator().manual_seed(0))
    assert _rel(onnx_model.predict_batch(x).numpy(), torch_model.predict_batch(x).numpy()) < 1e-4

    folder = tmp_path / "folder"
    ckpt = ["export", "--checkpoint", str(checkpoint)]
    assert main([*ckpt, "--format", "safetensors", "--out", str(folder), *size]) == 0
    assert DepthEstimator.from_pretrained(folder, device="cpu").height == 96  # the folder records the size
    assert main([*ckpt, "--out", str(tmp_path / "x.onnx"), "--model.arch", "r50"]) == 2
    assert "'model.arch' cannot be overridden" in capsys.readouterr().err
    assert not (tmp_path / "x.onnx").exists()


def test_a_failed_pose_export_leaves_neither_file(tmp_path, checkpoint, monkeypatch):
    """Both graphs land together or not at all: an old pair stays as it was, and no staging file is left."""
    import dipe.apps.export as export

    out = tmp_path / "depth.onnx"
    out.write_bytes(b"old depth")
    (tmp_path / "depth_pose.onnx").write_bytes(b"old pose")

    class Broken(torch.nn.Module):
        def __init__(self, pose_net, offsets):
            super().__init__()
            self.pose_net = pose_net

        def forward(self, frames):
            raise RuntimeError("pose graph broke")

    monkeypatch.setattr(export, "PoseGraph", Broken)
    with pytest.raises(RuntimeError, match="pose graph broke"):
        export_depth(checkpoint, "onnx", out, pose=True)
    assert out.read_bytes() == b"old depth"
    assert (tmp_path / "depth_pose.onnx").read_bytes() == b"old pose"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["depth.onnx", "depth_pose.onnx"]
